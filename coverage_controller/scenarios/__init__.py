"""Built-in scenarios (package data) and loading a scenario by name or path."""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path

import yaml

from ..core.config import ScenarioConfig, scenario_from_mapping
from ..core.errors import ScenarioError

__all__ = ["builtin_names", "load_scenario", "resolve_map_file", "scenario_text"]


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".yaml"))


def scenario_text(name_or_path: str | Path) -> tuple[str, str]:
    """The YAML text of a scenario and where it came from.

    ``name_or_path`` is a built-in name (see :func:`builtin_names`) or a path
    to a YAML file.

    Raises
    ------
    ScenarioError
        Unknown name or unreadable file (one line).
    """
    s = str(name_or_path)
    path = Path(s)
    if s.endswith((".yaml", ".yml")) or path.exists() or "/" in s:
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise ScenarioError("", f"cannot read scenario file {s}: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ScenarioError("", f"scenario file {s} is not UTF-8 text") from exc
    res = resources.files(__name__).joinpath(f"{s}.yaml")
    if not res.is_file():
        raise ScenarioError("", f"unknown scenario {s!r} (built-in: {', '.join(builtin_names())}; or give a path)")
    return res.read_text(encoding="utf-8"), f"builtin:{s}"


def parse_scenario(text: str, *, source: str = "<string>", default_name: str = "scenario") -> ScenarioConfig:
    """Parse and validate scenario YAML text."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise ScenarioError("", f"{source}:{where} is not valid YAML ({getattr(exc, 'problem', exc)})") from exc
    return scenario_from_mapping(data, default_name=default_name)


def load_scenario(name_or_path: str | Path) -> ScenarioConfig:
    """Load and validate a scenario by built-in name or YAML path.

    A relative ``map`` file is taken from the scenario's folder (a built-in's: the package's scenarios).
    """
    text, source = scenario_text(name_or_path)
    stem = Path(str(name_or_path)).stem
    return resolve_map_file(parse_scenario(text, source=source, default_name=stem), source)


def resolve_map_file(scenario: ScenarioConfig, source: str) -> ScenarioConfig:
    """``scenario`` with a relative ``map`` file taken from the folder of its ``source`` (:func:`scenario_text`'s)."""
    if scenario.map_file and not Path(scenario.map_file).is_absolute():
        base = Path(str(resources.files(__name__))) if source.startswith("builtin:") else Path(source).parent
        scenario = replace(scenario, map_file=str(base / scenario.map_file))
    return scenario
