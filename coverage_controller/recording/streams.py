"""Whose messages a stream holds: the controller's own status and diagnostics among those of other publishers.

One rule for ``covctl run``'s observer (live, from the message info) and the bag reader (from the recorded
MCAP ``sequence``, which the recorder sets to the DDS publication sequence number): see :class:`OwnSteps`.
"""

from __future__ import annotations

import math

__all__ = ["OwnSteps"]


class OwnSteps:
    """Which messages of a stream are the controller's own: the rule ``covctl run`` measures by.

    Jazzy's rclpy gives a subscription callback the message info of DDS (``source_timestamp``,
    ``received_timestamp``, ``publication_sequence_number``, ``reception_sequence_number``) but not the
    publisher's GID, so a message cannot be told from another publisher's by who sent it.  What identifies
    the controller's status and diagnostics instead: it publishes exactly one of each per step, from its
    first step on, so each writer's sequence number equals the step counter the message carries; and its
    steps go up (a restarted controller starts again at step 1, with a new writer whose sequence starts at
    1 too).  A message of another publisher fails one of the two: its writer's sequence is not its step,
    or its step does not follow the controller's.  A forger that numbers its messages by its own writer's
    sequence is taken as a restart only when the stream has been silent for :attr:`RESTART_SILENCE_S` (as a
    pose stream is re-anchored, docs/faults.md); one that outnumbers the controller's steps, or speaks before
    its first, can still pass: only DDS Security keeps such a node off the domain.

    Attributes
    ----------
    accepted, refused, unverified : int
        Messages taken, left out, and taken without a sequence number to check (an RMW that gives none).
    """

    #: seconds (receive time) without a message of the controller after which a step that does not go up is
    #: taken as a restarted controller's
    RESTART_SILENCE_S = 1.0

    def __init__(self) -> None:
        self.last = 0
        self.last_ns = -math.inf
        self.accepted = self.refused = self.unverified = 0

    def take(self, step: int, sequence: int | None, received_ns: int | None = None) -> bool:
        """Whether the message with step counter ``step``, publication sequence number ``sequence`` and receive
        time ``received_ns`` (ns; None: no restart is taken) is the controller's (and count it)."""
        if sequence is None:
            self.unverified += 1
            self.accepted += 1
            return True
        silent = received_ns is not None and received_ns - self.last_ns >= self.RESTART_SILENCE_S * 1e9
        if int(sequence) != int(step) or not (step > self.last or silent):
            self.refused += 1
            return False
        self.last = int(step)
        if received_ns is not None:
            self.last_ns = float(received_ns)
        self.accepted += 1
        return True
