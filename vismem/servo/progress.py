"""One progress / stall detector for every method (:class:`Progress`).

Progress along the path is a higher *rank* (the potential's i*, a baseline's segment,
the final phase), or at the same rank a *value* that falls (V, an IBVS error, |X_t|)
below its value at the last progress by ``stall_min_progress`` of it, or more visible
points *ahead* than ever at this rank. A
controller fails with "stall" once there was no progress for ``stall_s`` seconds (counted
in control periods: ``round(stall_s / dt)`` steps, so the rule does not depend on the rate).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from vismem.options import option


@dataclass(frozen=True)
class ProgressConfig:
    """The stall rule shared by the three methods."""

    MOVED_KEYS: ClassVar[dict[str, str]] = {"stall_steps": "servo.progress.stall_s (seconds)"}

    stall_s: float = option(
        4.0, doc="fail with 'stall' after this long without progress", unit="s", min=1e-3
    )
    stall_min_progress: float = option(
        0.01,
        doc="progress = a higher rank (i*, segment, final phase), or the law's value (V, the "
        "IBVS error, |X_t|) below its best by this fraction of it",
        min=0.0,
    )


def periods(seconds: float, dt_s: float) -> int:
    """Control periods in ``seconds`` (at least one): how a rule in seconds is counted."""
    return max(1, int(round(seconds / dt_s)))


class Progress:
    """Counts the steps since the last progress; see the module docstring."""

    def __init__(self, cfg: ProgressConfig, dt_s: float):
        self.cfg = cfg
        #: the stall limit in control periods
        self.stall_steps = periods(cfg.stall_s, dt_s)
        self.reset()

    def reset(self, rank: int = -1) -> None:
        """Start afresh (a new phase, a new set to attract): the next value is progress."""
        self.rank, self.best, self.ahead, self.idle_steps = rank, np.inf, 0, 0

    def update(self, rank: int, value: float, ahead: int = 0) -> None:
        """Record this step's rank, value and points ahead."""
        if rank > self.rank:
            self.rank, self.best, self.ahead, self.idle_steps = rank, value, ahead, 0
            return
        if rank == self.rank:
            # against the value at the last progress, not the running best: a value that
            # falls steadily but slowly (IBVS retreating, a far set approaching) progresses
            better = value < self.best * (1 - self.cfg.stall_min_progress)
            more = ahead > self.ahead
            if better or more:
                self.best = min(self.best, value)
                self.ahead = max(self.ahead, ahead)
                self.idle_steps = 0
                return
        self.idle_steps += 1

    def idle(self) -> None:
        """A step that cannot progress (the camera held still)."""
        self.idle_steps += 1

    @property
    def stalled(self) -> bool:
        return self.idle_steps >= self.stall_steps

    @property
    def half_stalled(self) -> bool:
        """Half the stall time without progress (when the potential escalates)."""
        return self.idle_steps >= self.stall_steps // 2
