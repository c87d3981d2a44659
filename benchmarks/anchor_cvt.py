"""Time CoverageControl's C++ ``CentralizedCVT`` step, the outside anchor of ``coverage bench``.

Run with the interpreter of a venv that has ``coverage-control`` (1.3.1), never ours:

    /path/to/anchor-venv/bin/python benchmarks/anchor_cvt.py --robots 15 --map-size 512 --steps 100

Only the C++ core is imported (``coverage_control._core``): the package's ``__init__`` imports torch,
which the anchor does not need, so the core is loaded under a stub package.  The timed part is what a
controller step is: ``ComputeActions`` and ``GetActions`` (``StepActions``, the library's simulator, is
timed apart).  Prints one JSON object.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
import types


def load_core() -> types.ModuleType:
    """``coverage_control._core`` without running ``coverage_control/__init__.py``."""
    for base in sys.path:
        pkg_dir = os.path.join(base, "coverage_control")
        if os.path.isdir(pkg_dir):
            break
    else:
        raise SystemExit("coverage_control is not installed in this interpreter")
    pkg = types.ModuleType("coverage_control")
    pkg.__path__ = [pkg_dir]
    sys.modules["coverage_control"] = pkg
    return importlib.import_module("coverage_control._core")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, required=True)
    ap.add_argument("--map-size", type=int, required=True, help="cells per side of the square map")
    ap.add_argument("--steps", type=int, default=100, help="timed steps (default 100)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed steps first (default 5)")
    args = ap.parse_args(argv)
    if args.robots < 1 or args.map_size < 16 or args.steps < 1 or args.warmup < 0:
        ap.error("robots >= 1, map-size >= 16, steps >= 1, warmup >= 0")
    core = load_core()
    p = core.Parameters()
    p.pWorldMapSize = args.map_size
    p.pRobotMapSize = args.map_size
    p.pRobotInitDist = float(args.map_size)        # the default (1024) puts robots off a smaller map
    p.pNumRobots = args.robots
    env = core.CoverageSystem(p)
    cvt = core.CentralizedCVT(p, env)
    step, sim = [], []
    for k in range(args.warmup + args.steps):
        t0 = time.perf_counter()
        cvt.ComputeActions()
        actions = cvt.GetActions()
        t1 = time.perf_counter()
        env.StepActions(actions)
        t2 = time.perf_counter()
        if k >= args.warmup:
            step.append(t1 - t0)
            sim.append(t2 - t1)
    step.sort()
    sim.sort()
    version = "?"
    try:
        from importlib.metadata import version as _version
        version = _version("coverage-control")
    except ImportError:
        pass
    print(json.dumps({"anchor": "CentralizedCVT", "version": version, "robots": args.robots,
                      "map_size": args.map_size, "steps": args.steps,
                      "step_ms_median": round(step[len(step) // 2] * 1e3, 3),
                      "step_ms_p90": round(step[int(0.9 * (len(step) - 1))] * 1e3, 3),
                      "sim_ms_median": round(sim[len(sim) // 2] * 1e3, 3)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
