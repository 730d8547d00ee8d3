"""The servo: the paper's visibility-potential controller, its baselines, the closed loop.

Parts (each in its module; README "Controller"):

- :mod:`vismem.servo.path_points`: :class:`~vismem.servo.path_points.PathPoints`, the
  path's points, sets, composed homographies and plane normals;
- :mod:`vismem.servo.perception`: :class:`~vismem.servo.perception.Perception`, tracking,
  fits, entries, visibility, one perception record per image;
- :mod:`vismem.servo.potential_law`: :class:`~vismem.servo.potential_law.PotentialLaw`,
  i*, the attracted points, the force;
- :mod:`vismem.servo.final_law`: :class:`~vismem.servo.final_law.FinalLaw`, the 2.5D law
  and the rule that starts it;
- :mod:`vismem.servo.progress`: :class:`~vismem.servo.progress.Progress`, the stall rule;
- :mod:`vismem.servo.controller`: :class:`PotentialController` (``--method potential``),
  their composition; :mod:`vismem.servo.baselines`: the two IBVS baselines, compositions
  of the same perception, final law and progress (their plan: :mod:`vismem.servo.ibvs_plan`);
- :mod:`vismem.servo.config`: :class:`ServoConfig`, the ``servo`` section, one subsection
  per part; :mod:`vismem.servo.record`: :class:`StepOutput`, the per-step record;
- :mod:`vismem.servo.loop`: :func:`~vismem.servo.loop.run_closed_loop`, render →
  controller → robot, with the per-step history and the ground-truth scoring.
"""

from vismem.servo.config import ServoConfig
from vismem.servo.controller import PotentialController
from vismem.servo.record import StepOutput

__all__ = ["PotentialController", "ServoConfig", "StepOutput"]
