"""What the report's figure assembly shares: the figures' stable file names, a figure as the
page shows it, and what several figures of one task are drawn from."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vismem.path import ImagePath
from vismem.report.loading import PROPOSED, TaskData, servo_params

#: stable file names of the figures (PNG; an SVG beside the line plots)
FIGURES = {
    "fig3": "fig3_potential.png",
    "fig4": "fig4_path.png",
    "fig5": "fig5_points_psi0.png",
    "fig6": "fig6_pp_trajectory.png",
    "fig7": "fig7_methods.png",
    "fig8": "fig8_rotated.png",
    "traj3d": "traj3d.png",
    "visible": "visible_istar.png",
    "twist": "twist.png",
    "potential": "potential.png",
    "anim": "anim_potential.gif",
}
#: the figures made only when a run is a floor robot's (robot.kind: unicycle)
FLOOR_ROBOT_FIGURES = {
    "floor": "floor_trajectory.png",
    "wheels": "wheel_commands.png",
}


@dataclass
class Figure:
    """One figure of the page: its files (the PNG first) and the words around it."""

    key: str
    title: str
    caption: str
    files: list[Path]
    note: str = ""


@dataclass
class Drawing:
    """One task's report figures being drawn into ``folder``, with what several of them use:
    the image size, the path images' borders and principal points in ψ0, the failed runs'
    reasons and the potential's parameters (k, t, C_free and where they came from)."""

    folder: Path
    td: TaskData
    size: tuple[int, int]
    borders: np.ndarray
    centres: np.ndarray
    stopped: dict[str, str]
    k: float
    t: float
    C_free: tuple[float, float, float, float]
    params_source: str

    @classmethod
    def of(cls, folder: Path, td: TaskData) -> Drawing:
        size = td.path.images[0].size
        k, t, C_free, source = servo_params(td.runs[PROPOSED], size)
        stopped = {
            m: str(r.summary.get("reason", ""))
            for m, r in td.runs.items()
            if not r.summary.get("converged", False)
        }
        return cls(
            folder,
            td,
            size,
            np.asarray(td.fig5["borders_uv_in_psi0"], float),
            _path_centres(td.path),
            stopped,
            k,
            t,
            C_free,
            source,
        )

    def out(self, key: str) -> Path:
        """Where figure ``key`` is written."""
        return self.folder / (FIGURES.get(key) or FLOOR_ROBOT_FIGURES[key])


def _path_centres(path: ImagePath) -> np.ndarray:
    """Each path image's principal point predicted into ψ0 through the path's homographies."""
    out = []
    for k, im in enumerate(path.images):
        G = path.i_G_k(0, k)
        q = G @ np.array([im.K[0, 2], im.K[1, 2], 1.0])
        out.append(q[:2] / q[2] if abs(q[2]) > 1e-12 else [np.nan, np.nan])
    return np.asarray(out, float)
