"""The structure holds: layers import downwards only (import-linter), ruff and mypy pass.

The contracts are in ``.importlinter``, the lint rules in ``ruff.toml`` and the type checking in
``mypy.ini``; this test runs the three tools on the source tree, as CI does.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600,
                          env={"PATH": f"{BIN}:/usr/bin:/bin", "PYTHONPATH": str(REPO), "HOME": str(REPO)})


def test_layers_import_downwards_only() -> None:
    res = _run(str(BIN / "lint-imports"), "--no-cache")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
    assert "broken" not in res.stdout.split("Contracts:")[-1].replace("0 broken", "")


def test_an_upward_import_breaks_the_layers_contract(tmp_path) -> None:
    """The contract is not vacuous: a core module importing the interface is reported."""
    bad = REPO / "coverage_controller" / "core" / "_upward_probe.py"
    bad.write_text("from ..interface import names  # noqa: F401\n")
    try:
        res = _run(str(BIN / "lint-imports"), "--no-cache")
    finally:
        bad.unlink()
    assert res.returncode != 0 and "coverage_controller.core._upward_probe" in res.stdout


def test_ruff() -> None:
    res = _run(str(BIN / "ruff"), "check", "--no-cache", ".")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]


@pytest.mark.slow
def test_mypy_on_the_core_and_the_interface() -> None:
    res = _run(str(BIN / "python"), "-m", "mypy", "--no-incremental")
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-2000:]
