"""Versioned, atomically written HDF5 artefacts (DESIGN.md §5).

Every artefact's root carries ``schema`` (``vismem.graph``), ``schema_version``,
``vismem_version``, ``created``, the resolved config as YAML and its sha256, and
the sha256 of its input artefacts (the idea of anndata's
``encoding-type``/``encoding-version``). Writers go through
:func:`write_artefact`, which writes a temporary file in the same folder and
renames it into place only when the writer finished without error, so a stage
killed at any moment leaves the previous artefact (or none), never a broken one.
Readers go through :func:`open_artefact`, which checks the schema and version
and names the command that makes the file when something is off.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path

import h5py
import numpy as np

from vismem import __version__
from vismem.errors import ArtefactError, BadInput

#: schema name → (current version, the command that writes it)
SCHEMAS: dict[str, tuple[int, str]] = {
    "vismem.base": (1, "vismem capture-base -w WS --config CONFIG (or --images DIR)"),
    "vismem.features": (1, "vismem build-graph -w WS"),
    "vismem.graph": (1, "vismem build-graph -w WS"),
    "vismem.index": (1, "vismem index -w WS"),
    "vismem.path": (1, "vismem plan-path -w WS ..."),
    "vismem.run": (1, "vismem servo-sim -w WS ..."),
}


#: the command line that runs the current stage, stored in every artefact it writes
#: (the CLI sets it; library callers may leave it empty)
command_line = ""


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse to replace an existing artefact unless ``overwrite``; call before any work."""
    if path.exists() and not overwrite:
        raise BadInput(
            f"{path} already exists. Pass --overwrite to replace it "
            "(the old file stays untouched until the new one is complete)."
        )


@contextlib.contextmanager
def write_artefact(
    path: Path,
    schema: str,
    *,
    config_yaml: str = "",
    inputs: Mapping[str, Path] | None = None,
    overwrite: bool = False,
) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file to write ``schema`` into, then rename it to ``path``.

    On any exception inside the ``with`` block the temporary file is removed
    and ``path`` is left exactly as it was.
    """
    if schema not in SCHEMAS:
        raise ValueError(f"unknown schema {schema}")
    path = Path(path)
    check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    input_hashes = {name: file_sha256(Path(p)) for name, p in (inputs or {}).items()}
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = schema
            f.attrs["schema_version"] = SCHEMAS[schema][0]
            f.attrs["vismem_version"] = __version__
            f.attrs["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
            f.attrs["config_yaml"] = config_yaml
            f.attrs["config_sha256"] = text_sha256(config_yaml)
            f.attrs["inputs_sha256"] = json.dumps(input_hashes, sort_keys=True)
            f.attrs["command"] = command_line
            yield f
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def open_artefact(path: Path, schema: str) -> h5py.File:
    """Open ``path`` read-only after checking it is a ``schema`` artefact of a known version."""
    path = Path(path)
    version, maker = SCHEMAS[schema]
    if not path.exists():
        raise ArtefactError(f"{path} does not exist. Make it first with `{maker}`.")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ArtefactError(
            f"{path} is not a readable HDF5 file ({e}). Remake it with `{maker}` and --overwrite."
        ) from None
    found = f.attrs.get("schema")
    found_version = f.attrs.get("schema_version")
    if found != schema:
        f.close()
        raise ArtefactError(
            f"{path} has schema {found!r}, expected {schema!r}. "
            f"It is not the file this stage reads; make it with `{maker}`."
        )
    if found_version is None or int(found_version) != version:
        f.close()
        raise ArtefactError(
            f"{path} is a {schema} artefact of version {found_version}, but this vismem "
            f"({__version__}) reads version {version}. Remake it with `{maker}` and --overwrite."
        )
    return f


def write_str_list(group: h5py.Group, name: str, values: list[str]) -> None:
    group.create_dataset(name, data=np.array(values, dtype=h5py.string_dtype()))


def read_str_list(group: h5py.Group, name: str) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in group[name][()]]


def read_attrs(obj: h5py.Group) -> dict:
    """Attributes of a group as Python values: JSON-encoded lists, mappings and nulls decoded
    (writers store those as JSON text), numpy scalars turned into Python numbers."""
    out = {}
    for key, value in obj.attrs.items():
        if isinstance(value, str) and (value[:1] in "[{" or value == "null"):
            with contextlib.suppress(json.JSONDecodeError):
                value = json.loads(value)
        if isinstance(value, np.generic):
            value = value.item()
        out[key] = value
    return out
