"""Issue 26's figure: a whole-footprint false claim before and after the evidence rule.

The run is :func:`~.noise_campaign.run_phantom` (a second publisher claims one agent's whole footprint as
target for a while, headless); its trace (phantom cells per step, where the agents end, the phantom cells left
at the end) is computed apart from plotting and saved as JSON, so a trace made on another checkout (the latch
of the commit before the evidence rule) is drawn beside today's::

    python -m coverage_controller.tools.phantom_figure trace paper_two_areas --out after.json
    python -m coverage_controller.tools.phantom_figure plot before.json after.json \
        --out docs/img/phantom_before_after.png

``trace`` takes ``--agent``, ``--start`` and ``--duration`` (3, 5 s and 40 s: the experiment of the issue).
A bad argument or file is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main", "phantom_trace", "plot_before_after"]


def phantom_trace(scenario_name: str, *, agent: int = 3, start: float = 5.0, duration: float = 40.0,
                  label: str = "") -> dict[str, Any]:
    """The trace of one false-claim run: :func:`~.noise_campaign.run_phantom` with its series, and the scene.

    Parameters
    ----------
    scenario_name : str
        A built-in scenario's name or a scenario file.
    agent : int
        The agent whose detection topic carries the false claims.
    start, duration : float
        When the claims start and how long they last (s).
    label : str
        What the trace is called in the figure (e.g. the commit it ran on).

    Returns
    -------
    dict
        JSON-able: ``label``, ``scenario``, ``agent``, ``start``, ``duration``, ``workspace`` ((V, 2) list),
        ``targets`` (list of (K, 2) lists), ``sensor_radius``, and run_phantom's keys with ``series``.
    """
    from ..scenarios import load_scenario
    from .noise_campaign import run_phantom

    sc = load_scenario(scenario_name)
    r = run_phantom(sc, agent=agent, start=start, duration=duration, series=True)
    return {"label": label, "scenario": scenario_name, "agent": agent, "start": start, "duration": duration,
            "workspace": np.asarray(sc.controller.workspace, dtype=float).tolist(),
            "targets": [np.asarray(t, dtype=float).tolist() for t in sc.targets],
            "sensor_radius": float(sc.agents.sensor_radius), **r}


def _scene(ax: Any, trace: dict[str, Any], title: str) -> None:
    from matplotlib.patches import Circle, Polygon

    ax.add_patch(Polygon(np.asarray(trace["workspace"]), closed=True, facecolor="0.92", edgecolor="0.4", lw=1.0))
    for tg in trace["targets"]:
        ax.add_patch(Polygon(np.asarray(tg), closed=True, facecolor=(0.9, 0.2, 0.2, 0.45), edgecolor="darkred"))
    ph = np.asarray(trace["phantom_at_end"], dtype=float).reshape(-1, 2)
    if len(ph):
        ax.scatter(ph[:, 0], ph[:, 1], s=4, marker="s", color="darkorange", zorder=3,
                   label=f"phantom cells at the end ({len(ph)})")
    pos = np.asarray(trace["final_positions"], dtype=float)
    sensing = np.asarray(trace["sensing_at_end"], dtype=bool)
    r = float(trace["sensor_radius"])
    for (x, y), on in zip(pos, sensing, strict=True):
        ax.add_patch(Circle((x, y), r, fill=False, lw=0.8, color="0.35" if on else "tab:blue",
                            ls="-" if on else "--", zorder=2))
    ax.scatter(pos[sensing, 0], pos[sensing, 1], s=18, color="black", zorder=4, label="on a target")
    if (~sensing).any():
        ax.scatter(pos[~sensing, 0], pos[~sensing, 1], s=40, marker="x", color="tab:blue", zorder=4,
                   label="on no target")
    a = int(trace["agent"])
    for i in sorted({a, *np.flatnonzero(~sensing).tolist()}):
        ax.annotate(f"agent_{i}", pos[i], textcoords="offset points", xytext=(6, 6), fontsize=8)
    ws = np.asarray(trace["workspace"])
    lo, hi = ws.min(axis=0), ws.max(axis=0)
    pad = 0.03 * float((hi - lo).max())
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    per = trace.get("agents_per_target")
    sent = ", ".join(f"agent_{i}" for i in trace.get("agents_sent_to_phantoms", [])) or "none"
    ax.set_title(f"{title}\nat the end ({trace['t'][-1]:.0f} s): {trace['on_targets']}/{trace['agents']} on targets"
                 f"{', ' + str(per) if per is not None else ''}\nseated on a phantom at some step: {sent}",
                 fontsize=9)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.85)


def plot_before_after(before: dict[str, Any], after: dict[str, Any], path: str | Path) -> Path:
    """Phantom cells over time, before and after, and where the agents end in each run; saved to ``path``.

    Parameters
    ----------
    before, after : dict
        Traces of :func:`phantom_trace` (of the same experiment).
    path : str or Path
        The PNG to write.

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13.5, 4.6))
    grid = fig.add_gridspec(1, 3, width_ratios=[1.45, 1, 1], wspace=0.28)
    ax = fig.add_subplot(grid[0])
    start, stop = float(after["start"]), float(after["start"]) + float(after["duration"])
    ax.axvspan(start, stop, color="0.9", label=f"false claims for agent_{after['agent']}")
    for trace, colour in ((before, "tab:red"), (after, "tab:green")):
        t = np.asarray(trace["t"], dtype=float)
        ax.plot(t, trace["phantom_cells"], color=colour, lw=1.4, label=trace["label"])
        last = float(trace["last_claim_s"])
        ax.plot([last + 10.0], [trace["phantom_cells_after"]], "o", color=colour, ms=5)
    ax.axvline(float(after["last_claim_s"]) + 10.0, color="0.4", ls=":", lw=1.0, label="10 s after the last claim")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_ylim(0, 1.6 * max(max(before["phantom_cells"]), max(after["phantom_cells"]), 10))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("phantom cells in the detected map")
    ax.set_title(f"{after['scenario']}: a whole-footprint false claim, {after['duration']:g} s\n"
                 f"10 s after the last claim: {before['phantom_cells_after']} phantom cells before, "
                 f"{after['phantom_cells_after']} after", fontsize=9)
    ax.legend(loc="lower left", bbox_to_anchor=(0.1, 0.2), fontsize=7)
    _scene(fig.add_subplot(grid[1]), before, before["label"])
    _scene(fig.add_subplot(grid[2]), after, after["label"])
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _load(path: str) -> dict[str, Any]:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise SystemExit(f"error: cannot read a trace from {path}: {err}") from None
    need = ("t", "phantom_cells", "final_positions", "sensing_at_end", "phantom_at_end", "workspace", "targets")
    if not isinstance(data, dict) or any(k not in data for k in need):
        raise SystemExit(f"error: {path} is not a trace of phantom_figure trace")
    return data


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coverage_controller.tools.phantom_figure", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("trace", help="run the false-claim experiment headless and save its trace (JSON)")
    t.add_argument("scenario")
    t.add_argument("--out", required=True)
    t.add_argument("--label", default="")
    t.add_argument("--agent", type=int, default=3)
    t.add_argument("--start", type=float, default=5.0)
    t.add_argument("--duration", type=float, default=40.0)
    f = sub.add_parser("plot", help="draw two traces, before and after")
    f.add_argument("before")
    f.add_argument("after")
    f.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        if args.what == "trace":
            trace = phantom_trace(args.scenario, agent=args.agent, start=args.start, duration=args.duration,
                                  label=args.label or "this checkout")
            Path(args.out).write_text(json.dumps(trace))
            print(f"{args.out}: {trace['phantom_cells_after']} phantom cells 10 s after the last claim, "
                  f"{trace['on_targets']}/{trace['agents']} on targets")
        else:
            out = plot_before_after(_load(args.before), _load(args.after), args.out)
            print(out)
    except SystemExit as err:
        print(err, file=sys.stderr)
        return 2
    except (OSError, ValueError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
