"""Narrow passages: a standstill short of the goal (the CBF deadlock) detected and resolved by a sidestep.

Two robots that meet head-on in a door or an aisle push their nominal commands
straight into each other's barrier: the CBF-QP's answer decays to zero and they
stand for good, each short of its goal (a known property of CBF-QPs: the
closed loop has equilibria where the nominal command is exactly opposed to a
barrier's gradient).  :class:`DeadlockResolver` does two things, before the QP
and on the nominal commands only (the QP keeps every barrier as before, so the
safety argument of docs/safety.md is untouched):

- **detection**: an agent is at a standstill when it has stayed within
  ``speed * window`` metres of one point for ``window`` seconds while its
  nominal command was at least ``min_command`` all that time (it wants to go,
  and cannot), and another agent within ``reach`` stands so too: a deadlock
  takes two that both want to move.  An agent pressed against one that rests
  at its own goal (a recruit whose nearest point of a target is taken) is no
  deadlock a sidestep resolves, and is left alone; so is an agent covering a
  target (the caller's ``eligible``: pressed together at the barrier is the
  paper's coverage with ``d_min``, not a deadlock).  An agent that senses a
  target (the caller's ``keep``) is never turned, as it could only be turned
  off the target (behind a wall stub, out of sight), but it still counts as
  standing for a neighbour, which then sidesteps alone;
- **resolution**: a consistent sidestep: for ``hold`` seconds its nominal
  command is turned clockwise by ``angle`` degrees, the same sense for every
  agent.  Two robots facing each other both turn to their own right, so they
  move apart across their line of sight and pass right side to right side, as
  road traffic does; a third one queuing behind turns the same way.  The
  rotation is deterministic (no random perturbation), so a recorded run
  replays exactly.

An agent that moves (more than ``speed * window`` from where its window began)
or whose nominal command drops below ``min_command`` (it is at its goal) starts
a new window: an agent at rest on its goal is never at a standstill.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import finite_positive, require
from .errors import ConfigError

__all__ = ["DeadlockConfig", "DeadlockResolver"]


@dataclass(frozen=True)
class DeadlockConfig:
    """The standstill rule (a scenario's ``map.deadlock`` section; docs/maps.md, "Narrow passages").

    Attributes
    ----------
    enabled : bool
        Whether the rule runs (on a map; without one the controller never uses it).
    window : float
        Seconds an agent must stand before it counts as at a standstill.  2 s: 40 control periods at
        20 Hz, longer than the few periods two agents passing each other slowly stand nearly still.
    speed : float
        m/s: standing means moving less than ``speed * window`` (0.025 m/s: 5 cm in 2 s, a tenth of
        the slowest sliding round a neighbour measured in a door).
    min_command : float
        m/s: the nominal command must stay at least this large over the window (0.1: with the default
        gain 1, a goal more than 10 cm away), so an agent resting on its goal never sidesteps.
    angle : float
        Degrees the nominal command is turned clockwise while sidestepping (60: enough across the line
        of sight to get round a robot in a 2 ``d_min`` door in one ``hold``, with half the command still
        along the way).
    hold : float
        Seconds the sidestep lasts once started (3 s: at 0.5 m/s, 1.3 m across and along).
    yield_angle : float
        Degrees the nominal command of an agent that gives way is turned clockwise (150: back out, and to
        the right).  An agent gives way at a standstill that follows its previous sidestep within two
        windows (the sidestep did not free it: a jam of several agents, two abreast each way in an
        aisle) when an agent of higher priority (a lower index) is within ``reach`` of it.
    """

    enabled: bool = True
    window: float = 2.0
    speed: float = 0.025
    min_command: float = 0.1
    angle: float = 60.0
    hold: float = 3.0
    yield_angle: float = 150.0

    def __post_init__(self) -> None:
        require(isinstance(self.enabled, bool), "enabled", f"must be true or false, got {self.enabled!r}",
                ConfigError)
        for key in ("window", "speed", "min_command", "hold"):
            finite_positive(getattr(self, key), key)
        for key in ("angle", "yield_angle"):
            a = getattr(self, key)
            require(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and 0 < a <= 180,
                    key, f"must be a number of degrees above 0 and at most 180, got {a!r}", ConfigError)


class DeadlockResolver:
    """Standstills short of the goal, found per agent, and the sidestep that resolves them.

    Parameters
    ----------
    n_agents : int
    config : DeadlockConfig
    reach : float
        Metres within which another standing agent makes a standstill a deadlock, and an agent of higher
        priority makes an agent at a repeated standstill give way (the controller's: twice ``d_min``, the
        neighbours of a jam).

    Attributes
    ----------
    sidestepping : (N,) bool
        Agents whose nominal command the last :meth:`adjust` turned.
    yielding : (N,) bool
        Those of them giving way (turned by ``yield_angle``).
    standstills : int
        Standstills detected so far (each starts a sidestep).
    """

    def __init__(self, n_agents: int, config: DeadlockConfig, *, reach: float) -> None:
        finite_positive(reach, "reach")
        self.n = int(n_agents)
        self.config = config
        self.reach = float(reach)
        self._anchor = np.full((self.n, 2), np.nan)     # where each agent's current window began
        self._since = np.full(self.n, np.nan)           # and when
        self._until = np.full(self.n, -np.inf)          # end of each agent's sidestep
        self._yield = np.zeros(self.n, dtype=bool)      # the current sidestep gives way
        self.sidestepping = np.zeros(self.n, dtype=bool)
        self.yielding = np.zeros(self.n, dtype=bool)
        self.standstills = 0
        self._turn, self._back = _clockwise(config.angle), _clockwise(config.yield_angle)

    def adjust(self, t: float, positions: np.ndarray, u_nom: np.ndarray, active: np.ndarray, *,
               eligible: np.ndarray | None = None, keep: np.ndarray | None = None) -> np.ndarray:
        """The nominal commands with every agent at a standstill (or still sidestepping) turned.

        Parameters
        ----------
        t : float
            The step's time (s).
        positions : (N, 2) float
            NaN rows for agents with no known position.
        u_nom : (N, 2) float
            The nominal commands (not modified).
        active : (N,) bool
            The agents controlled this step; the others' windows start again.
        eligible : (N,) bool, optional
            The agents that may be at a standstill (default all active ones); the others' windows start
            again (the controller leaves out agents covering a target).
        keep : (N,) bool, optional
            Agents never turned, though they count as standing for their neighbours (the controller's:
            those that sense a target; a sidestep could only take them off it, e.g. behind a wall).

        Returns
        -------
        (N, 2) float
            A new array: ``u_nom`` with the rows of the sidestepping agents turned clockwise by ``angle``.
        """
        c = self.config
        pos = np.asarray(positions, dtype=float).reshape(self.n, 2)
        un = np.array(u_nom, dtype=float).reshape(self.n, 2)
        act = np.asarray(active, dtype=bool).reshape(self.n) & np.all(np.isfinite(pos), axis=1)
        wants = act & (np.hypot(un[:, 0], un[:, 1]) >= c.min_command)
        if eligible is not None:
            wants &= np.asarray(eligible, dtype=bool).reshape(self.n)
        with np.errstate(invalid="ignore"):
            moved = np.hypot(*(pos - self._anchor).T)
        # a new window: not controlled, no wish to move, moved away, or no window yet
        restart = ~wants | ~(moved <= c.speed * c.window)
        self._anchor[restart] = pos[restart]
        self._since[restart] = t
        self._since[~wants] = np.nan
        standing = wants & (t - self._since >= c.window - 1e-9)
        stalled = standing & (t >= self._until)
        if stalled.any():
            # a deadlock takes two: another agent within reach stands too (or is sidestepping already)
            others = np.flatnonzero(standing | (act & (t < self._until)))
            for i in np.flatnonzero(stalled):
                near = others[(others != i) & (np.hypot(*(pos[others] - pos[i]).T) <= self.reach)]
                stalled[i] = len(near) > 0
        kept = np.zeros(self.n, dtype=bool) if keep is None else np.asarray(keep, dtype=bool).reshape(self.n)
        stalled &= ~kept
        if stalled.any():
            self.standstills += int(np.count_nonzero(stalled))
            # a standstill soon after a sidestep (it did not free the agent) gives way to a higher-priority
            # neighbour, if there is one
            again = stalled & (t <= self._until + 2.0 * c.window + 1e-9)
            for i in np.flatnonzero(stalled):
                near = np.flatnonzero(act[:i] & (np.hypot(*(pos[:i] - pos[i]).T) <= self.reach))
                self._yield[i] = bool(again[i] and len(near))
            self._until[stalled] = t + c.hold
            # its window starts again when the sidestep ends: a standstill after it is a new one
            self._anchor[stalled] = pos[stalled]
            self._since[stalled] = t + c.hold
        self.sidestepping = act & (t < self._until) & ~kept
        self.yielding = self.sidestepping & self._yield
        side = self.sidestepping & ~self.yielding
        un[side] = un[side] @ self._turn.T
        un[self.yielding] = un[self.yielding] @ self._back.T
        return un


def _clockwise(degrees: float) -> np.ndarray:
    """(2, 2) float: the rotation clockwise by ``degrees``."""
    a = math.radians(degrees)
    return np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
