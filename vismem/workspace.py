"""Where each artefact lives inside a workspace folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Workspace:
    root: Path

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    @property
    def base(self) -> Path:
        return self.root / "base.h5"

    @property
    def features(self) -> Path:
        return self.root / "features.h5"

    @property
    def graph(self) -> Path:
        return self.root / "graph.h5"

    @property
    def index(self) -> Path:
        return self.root / "index.h5"

    def path(self, task: str) -> Path:
        return self.root / "paths" / f"{task}.h5"

    def run(self, task: str, method: str) -> Path:
        return self.root / "runs" / task / f"{method}.h5"

    @property
    def report(self) -> Path:
        return self.root / "report"
