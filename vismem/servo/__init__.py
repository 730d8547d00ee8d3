"""The servo loop: the paper's visibility-potential controller and the simulated closed loop.

- :mod:`vismem.servo.controller`: :class:`PotentialController` (``--method potential``),
  fed only by the live images, the :class:`~vismem.path.ImagePath` and the intrinsics.
- :mod:`vismem.servo.loop`: :func:`run_closed_loop`, render → controller → robot, with the
  per-step history and the ground-truth scoring.
"""

from vismem.servo.controller import PotentialConfig, PotentialController, StepOutput

__all__ = ["PotentialConfig", "PotentialController", "StepOutput"]
