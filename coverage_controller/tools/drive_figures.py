"""How well a run's commands suit robots with inertia: the figures of issue #23, from a run's directory.

From the bag (:func:`~coverage_controller.recording.reader.read_recorded`): the share of agent-steps the
controller held as *not following its commands* (``uncontrolled_agents`` of ``coverage/status``) and the most
held at once; of the commands (``cmd_vel``, body frame) the share of moving ones that reverse, and that
reverse at (nearly) full speed while turning; and, for a unicycle, how often the turn command changes sign
while its robot is at rest.  From ``run.npz`` (:func:`~coverage_controller.results.load_run`, the observer's
ground truth): how many agents sense a target at the end, and the minimum true pairwise distance.

    python -m coverage_controller.tools.drive_figures bags/run_paper_two_areas_.../ [more runs ...]

prints one JSON object per run.  The array functions (:func:`held_figures`, :func:`command_figures`,
:func:`turn_flips_at_rest`) take plain arrays, so other tools and tests use them on any recording.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..recording.reader import read_recorded
from ..results import load_run

__all__ = ["DriveFigures", "command_figures", "drive_figures", "held_figures", "main", "turn_flips_at_rest"]

#: a command is moving when its linear speed exceeds this (m/s) or its turn rate TURN_EPS (rad/s)
MOVING_EPS = 0.01
TURN_EPS = 1e-3
#: an agent's own flip rate counts for the worst one once it was at rest this long (min)
MIN_REST_MINUTES = 0.25


@dataclass(frozen=True)
class DriveFigures:
    """The figures of one run.

    Attributes
    ----------
    run : str
    agents, steps : int
        Agents, and control steps with a core step (the controller not waiting for agents).
    held_share : float
        Agent-steps listed in ``uncontrolled_agents`` over all agent-steps of ``steps``.
    held_max : int
        The most agents listed at once.
    sensing_at_end : int or None
        Agents whose disk meets a target at the end (ground truth; None without ``run.npz``).
    min_true_distance : float or None
        Minimum pairwise distance of the true positions (m).
    moving_commands : int
        Agent-steps whose command moves (speed > ``MOVING_EPS`` or turn > ``TURN_EPS``).
    reverse_share : float
        Of those, the share with ``linear.x < -MOVING_EPS``.
    reverse_turn_full_share : float
        Of those, the share reversing at >= 90 % of the speed limit while turning (``|w| > 0.1`` rad/s).
    rest_minutes : float
        Agent-minutes at rest (:func:`turn_flips_at_rest`).
    turn_flips_per_minute : float or None
        Sign changes of the turn command per agent-minute at rest (None: no time at rest, or holonomic).
    turn_flips_per_minute_max : float or None
        The most of one agent, over its own time at rest (of the agents at rest at least
        ``MIN_REST_MINUTES``).
    """

    run: str
    agents: int
    steps: int
    held_share: float
    held_max: int
    sensing_at_end: int | None
    min_true_distance: float | None
    moving_commands: int
    reverse_share: float
    reverse_turn_full_share: float
    rest_minutes: float
    turn_flips_per_minute: float | None
    turn_flips_per_minute_max: float | None


def held_figures(held: np.ndarray) -> tuple[float, int]:
    """Share of held agent-steps and the most held at once, of ``held`` (T, N) bool."""
    h = np.asarray(held, dtype=bool)
    if h.size == 0:
        return 0.0, 0
    return float(h.mean()), int(h.sum(axis=1).max())


def command_figures(velocities: np.ndarray, *, max_speed: float) -> tuple[int, float, float]:
    """Moving commands, the share that reverse, and the share that reverse at full speed while turning.

    Parameters
    ----------
    velocities : (T, N, 3) float
        Body-frame commands ``(vx, vy, wz)``; NaN rows (no command recorded) are left out.
    max_speed : float
        The linear speed limit (m/s).

    Returns
    -------
    moving : int
    reverse_share, reverse_turn_full_share : float
        0 when nothing moves.
    """
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    v = v[np.all(np.isfinite(v), axis=1)]
    moving = (np.abs(v[:, 0]) > MOVING_EPS) | (np.abs(v[:, 2]) > TURN_EPS)
    count = int(moving.sum())
    if not count:
        return 0, 0.0, 0.0
    m = v[moving]
    reverse = m[:, 0] < -MOVING_EPS
    full_turn = reverse & (m[:, 0] <= -0.9 * max_speed) & (np.abs(m[:, 2]) > 0.1)
    return count, float(reverse.mean()), float(full_turn.mean())


def turn_flips_at_rest(t: np.ndarray, positions: np.ndarray, turn: np.ndarray, *, rest_radius: float = 0.01,
                       rest_window: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Sign changes of the turn command while the robot is at rest.

    An agent is at rest at a step when none of its positions over the last ``rest_window`` seconds is more
    than ``rest_radius`` from its position at that step.  A flip is a step at rest, after a step at rest,
    whose turn command and the previous one are both beyond ``TURN_EPS`` and of opposite signs.

    Parameters
    ----------
    t : (T,) float
        Step times (s), increasing.
    positions : (T, N, 2) float
        The agents' positions (NaN: unknown, never at rest).
    turn : (T, N) float
        Turn commands ``angular.z`` (rad/s).
    rest_radius, rest_window : float

    Returns
    -------
    rest_minutes : (N,) float
        Each agent's minutes at rest (its steps at rest times the median step).
    flips : (N,) int
        Flips of each agent.
    """
    tt = np.asarray(t, dtype=float)
    p = np.asarray(positions, dtype=float)
    w = np.asarray(turn, dtype=float)
    n_t, n = w.shape
    if n_t < 2:
        return np.zeros(n), np.zeros(n, dtype=int)
    dt = float(np.median(np.diff(tt)))
    rest = np.all(np.isfinite(p), axis=2)
    start = np.searchsorted(tt, tt - rest_window - 1e-9)
    rest &= (tt - tt[0] >= rest_window - 1e-9)[:, None]    # a whole window of history
    for k in range(n_t):
        if start[k] < k:
            d = np.linalg.norm(p[start[k]:k] - p[k], axis=2)
            rest[k] &= ~np.any(~(d <= rest_radius), axis=0)   # NaN counts as moved
    sign = np.where(np.abs(w) > TURN_EPS, np.sign(w), 0.0)
    flip = rest[1:] & rest[:-1] & (sign[1:] * sign[:-1] < 0)
    return rest.sum(axis=0) * dt / 60.0, flip.sum(axis=0).astype(int)


def drive_figures(run_dir: str | Path, *, rest_radius: float = 0.01, rest_window: float = 1.0) -> DriveFigures:
    """The figures of the run in ``run_dir`` (its ``bag/``, and its ``run.npz`` when there is one).

    Raises
    ------
    BagNotFoundError, BagFormatError
        No readable covctl bag in ``run_dir/bag`` (or ``run_dir`` itself is the bag).
    """
    path = Path(run_dir)
    bag = path / "bag" if (path / "bag").is_dir() else path
    rec = read_recorded(bag)
    steps = [s for s in rec.steps if not s.waiting]
    index = {a: i for i, a in enumerate(rec.agents)}
    n = len(rec.agents)
    held = np.zeros((len(steps), n), dtype=bool)
    for k, s in enumerate(steps):
        for name in s.status.get("uncontrolled_agents", []):
            if name in index:
                held[k, index[name]] = True
    share, most = held_figures(held)
    vel = np.array([s.velocities for s in steps]).reshape(-1, n, 3) if steps else np.zeros((0, n, 3))
    moving, rev, rev_full = command_figures(vel, max_speed=rec.scenario.agents.max_speed)
    rest_minutes = 0.0
    per_min: float | None = None
    per_min_max: float | None = None
    if rec.setup.robot.unicycle and steps:
        t = np.array([s.t for s in steps])
        poses = np.array([s.poses for s in steps]).reshape(-1, n, 3)
        rest, flips = turn_flips_at_rest(t, poses[:, :, :2], np.nan_to_num(vel[:, :, 2]),
                                         rest_radius=rest_radius, rest_window=rest_window)
        rest_minutes = float(rest.sum())
        if rest_minutes > 0:
            per_min = float(flips.sum()) / rest_minutes
            long = rest >= MIN_REST_MINUTES
            per_min_max = float(np.max(flips[long] / rest[long])) if long.any() else None
    sensing_end: int | None = None
    min_true: float | None = None
    if (path / "run.npz").is_file():
        run = load_run(path)
        if len(run.t):
            sensing_end = int(run.sensing[-1].sum())
            finite = run.min_distance[np.isfinite(run.min_distance)]
            min_true = float(finite.min()) if len(finite) else None
    return DriveFigures(run=str(path), agents=n, steps=len(steps), held_share=share, held_max=most,
                        sensing_at_end=sensing_end, min_true_distance=min_true, moving_commands=moving,
                        reverse_share=rev, reverse_turn_full_share=rev_full, rest_minutes=rest_minutes,
                        turn_flips_per_minute=per_min, turn_flips_per_minute_max=per_min_max)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the figures of each run directory given, one JSON object a line; exit 2 on a bad one."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or any(a.startswith("-") for a in args):
        print("usage: python -m coverage_controller.tools.drive_figures RUN_DIR [RUN_DIR ...]", file=sys.stderr)
        return 2
    for a in args:
        try:
            fig = drive_figures(a)
        except (OSError, ValueError) as exc:
            print(f"drive_figures: {a}: {exc}", file=sys.stderr)
            return 2
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v)
                          for k, v in asdict(fig).items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
