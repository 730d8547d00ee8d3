"""Reading the YAML files users write (configs, intrinsics), strictly.

PyYAML's ``safe_load`` follows YAML 1.1, which lets three things through that
poison results or the error path: ``1e-9`` is a *string* there (YAML 1.2 and
every user read it as a number); a key given twice silently keeps the last
value; and aliases are expanded on use, so a few hundred bytes of nested
aliases become gigabytes the moment a value is shown in an error message.
:func:`load_yaml` reads numbers as YAML 1.2 does, refuses duplicate keys and
aliases, and refuses files that are not text, each with a
:class:`~vismem.errors.ConfigError` naming the file, line and column.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from vismem.errors import ConfigError

#: a YAML file users write is a few kilobytes; anything far larger is not a config
MAX_YAML_BYTES = 4 << 20

_FLOAT = "tag:yaml.org,2002:float"


class StrictLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats, no duplicate keys and no aliases."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None,
                None,
                f"alias *{event.anchor} refused: vismem files do not accept YAML aliases; "
                "write the value out",
                event.start_mark,
            )
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    hash(key)
                except TypeError:
                    continue  # reported by the base class as an unhashable key
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"duplicate key {key!r} (first at line {seen[key].line + 1}); "
                        "give each key once",
                        key_node.start_mark,
                    )
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep)


# YAML 1.2's float syntax (1e-9, 1E+3, .5, -.inf, .nan), replacing YAML 1.1's, which requires
# a dot in the mantissa; a copy of the table so that yaml.SafeLoader itself is unchanged
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag != _FLOAT]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
StrictLoader.add_implicit_resolver(
    _FLOAT,
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)[eE][-+]?[0-9]+
        |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, source: str = "") -> Any:
    """Parse YAML text strictly; errors name ``source``, line and column."""
    label = f"{source}: " if source else ""
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - StrictLoader is a SafeLoader
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{label}not valid YAML{where}: {problem}.") from None


def load_yaml(path: Path, what: str = "config file") -> Any:
    """Read and parse the YAML file ``path`` (``what`` names it in messages)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_YAML_BYTES:
            raise ConfigError(
                f"{path}: {size} bytes is not a {what} (at most {MAX_YAML_BYTES >> 20} MiB)."
            )
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found.") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder; expected a YAML {what}.") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the {what} ({e.strerror}).") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"{path}: not a text file (byte {e.start} is not UTF-8); expected a YAML {what}."
        ) from None
    if "\x00" in text:
        raise ConfigError(f"{path}: not a text file (it holds NUL bytes); expected a YAML {what}.")
    return parse_yaml(text, str(path))
