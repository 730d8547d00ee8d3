"""The vismem config file: one YAML mapping of sections, each a typed option object.

A config file names only what it changes; every other option keeps its
documented default. Unknown sections or keys, wrong types and out-of-range
values are :class:`~vismem.errors.ConfigError` naming the file and the dotted
key path. Each stage stores the resolved sections it used in its artefact.
"""

from __future__ import annotations

import importlib
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from vismem.errors import ConfigError
from vismem.options import did_you_mean, from_mapping, shown, shown_key, to_plain
from vismem.yamlio import load_yaml, parse_yaml

#: section name → (module, option class, what it configures)
SECTIONS: dict[str, tuple[str, str, str]] = {
    "scene": ("vismem.sim.scene", "SceneConfig", "the simulated world: photos on the plane z = 0"),
    "camera": ("vismem.sim.camera", "CameraConfig", "the pinhole camera and its sensor"),
    "base": ("vismem.stages.capture_base", "BaseViewsConfig", "the simulated base's views"),
    "features": ("vismem.features", "FeatureConfig", "interest points and descriptors"),
    "matching": ("vismem.matching", "MatchConfig", "robust pairwise matching, the edge rule"),
    "graph": ("vismem.stages.build_graph", "GraphConfig", "which pairs build-graph tests"),
    "graph_checks": (
        "vismem.graph_checks",
        "GraphChecksConfig",
        "build-graph's checks of the graph against false edges (repeated content)",
    ),
    "index": ("vismem.retrieval", "IndexConfig", "the k-NN voting retrieval index"),
    "plan": ("vismem.stages.plan_path", "PlanConfig", "linking request images, the path"),
    "task": ("vismem.stages.plan_path", "TaskConfig", "the simulated task's initial/desired views"),
    "servo": (
        "vismem.servo.config",
        "ServoConfig",
        "the servo controller: perception, the potential and final laws, the stall rule",
    ),
    "ibvs_sequential": (
        "vismem.servo.baselines",
        "IBVSSequentialConfig",
        "baseline [18]: planned trajectory between path images, IBVS tracking",
    ),
    "ibvs_switching": (
        "vismem.servo.baselines",
        "IBVSSwitchingConfig",
        "baseline: IBVS to the next path image, switching early",
    ),
    "loop": ("vismem.servo.loop", "LoopConfig", "the simulated closed loop"),
    "robot": ("vismem.sim.robot", "RobotConfig", "the robot carrying the camera"),
}


@cache
def section_class(name: str) -> type:
    module, cls, _ = SECTIONS[name]
    return getattr(importlib.import_module(module), cls)


class Config:
    """Resolved config: ``cfg.servo.k``. Sections not in the file take their defaults."""

    def __init__(self, data: dict[str, Any] | None = None, source: Path | None = None):
        data = data or {}
        self.source = source
        label = f"{source}: " if source else ""
        if not isinstance(data, dict):
            raise ConfigError(f"{label}expected a mapping of sections at the top level.")
        unknown = sorted(str(k) for k in data if k not in SECTIONS)
        if unknown:
            raise ConfigError(
                f"{label}{shown_key(unknown[0])}: unknown section."
                f"{did_you_mean(unknown[0], SECTIONS)} Known sections: {', '.join(SECTIONS)}."
            )
        self._raw = data
        self._sections: dict[str, Any] = {}
        try:
            for name in data:
                self._sections[name] = from_mapping(section_class(name), data[name], name)
        except ConfigError as e:
            raise ConfigError(f"{label}{e}") from None

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name not in SECTIONS:
            raise AttributeError(name)
        if name not in self._sections:
            self._sections[name] = section_class(name)()
        return self._sections[name]

    def given(self, section: str) -> bool:
        """Whether the config file sets ``section`` (rather than leaving its defaults)."""
        return section in self._raw

    def check_same_world(self, world: Config, base: Path) -> None:
        """Refuse a ``scene`` or ``camera`` section that differs from the world ``base`` was
        rendered in: stages after capture-base render that world, and a different camera
        would otherwise be ignored without a word."""
        for section in ("scene", "camera"):
            if not self.given(section):
                continue
            mine, theirs = to_plain(getattr(self, section)), to_plain(getattr(world, section))
            if mine != theirs:
                key = next(k for k in mine if mine[k] != theirs.get(k))
                raise ConfigError(
                    f"{self.source or 'the config'}: {section}.{key} is {shown(mine[key])} but "
                    f"{base} was rendered with {shown(theirs.get(key))}. Later stages render the "
                    f"base's world; remove the {section} section, or remake the base with this "
                    "config (`vismem capture-base --config ... --overwrite`)."
                )

    def replace(self, section: str, obj: Any) -> Config:
        """A copy with one section replaced (e.g. a CLI flag overriding a config value)."""
        out = Config.__new__(Config)
        out.source, out._raw = self.source, self._raw
        out._sections = {**self._sections, section: obj}
        return out

    def to_yaml(self, sections: list[str] | None = None) -> str:
        """The resolved YAML of ``sections`` (all when None), stored in artefacts."""
        names = sections or list(SECTIONS)
        return yaml.safe_dump(
            {n: to_plain(getattr(self, n)) for n in names}, sort_keys=False, default_flow_style=None
        )


def load_config(path: Path | None) -> Config:
    """Parse a YAML config file (None: every default)."""
    if path is None:
        return Config()
    path = Path(path)
    return Config(load_yaml(path, "config file") or {}, source=path)


def config_from_yaml(text: str) -> Config:
    """Rebuild the config stored in an artefact's ``config_yaml``."""
    return Config(parse_yaml(text, "the artefact's stored config") or {})
