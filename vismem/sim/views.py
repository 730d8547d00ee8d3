"""Camera views named in a config: a position above the plane and a viewing direction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vismem.options import option


@dataclass(frozen=True)
class ViewSpec:
    """A camera pose over the plane z = 0, looking down (see ``look_down_pose``)."""

    xyz: tuple[float, float, float] = option(doc="optical centre in the world", unit="m")
    yaw_deg: float = option(
        0.0, doc="rotation about the world z axis (0: image x along world +x)", unit="deg"
    )
    tilt_deg: float = option(
        0.0, doc="angle of the optical axis from the plane's normal", unit="deg", min=0, max=80
    )
    tilt_azimuth_deg: float = option(
        0.0, doc="world direction towards which the optical axis tilts", unit="deg"
    )
    name: str = option("", doc="name of the view (base views: generated when empty)")

    def w_T_c(self) -> np.ndarray:
        from vismem.sim.camera import look_down_pose

        return look_down_pose(
            self.xyz,
            yaw_deg=self.yaw_deg,
            tilt_deg=self.tilt_deg,
            tilt_azimuth_deg=self.tilt_azimuth_deg,
        )

    def validate(self, where: str) -> None:
        from vismem.errors import ConfigError

        if self.xyz[2] <= 0:
            raise ConfigError(f"{where}.xyz: the camera must be above the plane (z > 0 m).")
