"""The ``servo`` config section: one subsection per part of the controller.

``servo.perception`` (:mod:`vismem.servo.perception`), ``servo.potential``
(:mod:`vismem.servo.potential_law`), ``servo.final`` (:mod:`vismem.servo.final_law`),
``servo.progress`` (:mod:`vismem.servo.progress`), and the plane-distance estimate d̂
every method scales its translation by. The baselines' own laws have their sections
(``ibvs_sequential``, ``ibvs_switching``) and share the rest of this one.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

from vismem.options import option
from vismem.posture import PostureConfig
from vismem.servo.final_law import FinalLawConfig
from vismem.servo.perception import PerceptionConfig
from vismem.servo.potential_law import PotentialLawConfig
from vismem.servo.progress import ProgressConfig

_FINAL = {
    "final_gain": "gain",
    "final_tol_translation": "tol_translation",
    "final_tol_rotation_deg": "tol_rotation_deg",
    "final_switch_overlap": "switch_overlap",
    "final_switch_min_points": "switch_min_points",
}


@dataclass(frozen=True)
class ServoConfig:
    """The servo controller's parts (the potential's, and the baselines' shared ones)."""

    #: keys of the one-level section of earlier versions → where they live now
    MOVED_KEYS: ClassVar[dict[str, str]] = {
        **{f.name: f"servo.perception.{f.name}" for f in fields(PerceptionConfig)},
        **{f.name: f"servo.potential.{f.name}" for f in fields(PotentialLawConfig)},
        "appearance_gain": "servo.potential.distance_gain and servo.potential.tilt_gain",
        **{k: f"servo.final.{v}" for k, v in _FINAL.items()},
        "stall_steps": "servo.progress.stall_s (seconds now)",
        "max_blind_steps": "servo.perception.max_blind_s (seconds now)",
        "max_entries_per_step": "servo.perception.max_entries_per_s (per second now)",
        "entry_cooldown_steps": "servo.perception.entry_cooldown_s (seconds now)",
        "anchor_every": "servo.perception.anchor_period_s (seconds now)",
        "final_hold_steps": "servo.final.hold_s (seconds now)",
        "stall_min_progress": "servo.progress.stall_min_progress",
    }

    plane_distance_m: float = option(
        0.3,
        doc="d̂, estimate of the path cameras' distance to the plane; translations are "
        "known up to d and are scaled by d̂",
        unit="m",
        min=1e-6,
    )
    perception: PerceptionConfig = option(
        default_factory=PerceptionConfig,
        doc="tracking, homographies, entering points, visibility, losing the view",
    )
    potential: PotentialLawConfig = option(
        default_factory=PotentialLawConfig, doc="the visibility-potential law (i*, force)"
    )
    final: FinalLawConfig = option(
        default_factory=FinalLawConfig, doc="the final 2.5D law, its start and convergence"
    )
    progress: ProgressConfig = option(
        default_factory=ProgressConfig, doc="the stall rule of every method"
    )
    posture: PostureConfig = option(
        default_factory=PostureConfig,
        doc="a floor robot's final law (robot.kind: unicycle), in place of the 2.5D law",
    )

    def safeguards(self) -> dict[str, bool | str]:
        """Each safeguard's switch, by its dotted key (recorded in every run artefact)."""
        p = self.potential
        return {
            "potential.damped": p.damped,
            "potential.attract": p.attract,
            "potential.weighted": p.weighted,
            "potential.appearance": p.appearance,
            "potential.next_sets": p.next_sets,
            "potential.escalation": p.escalation,
            "final.hold": self.final.hold,
            "perception.visibility_rule": self.perception.visibility_rule,
        }
