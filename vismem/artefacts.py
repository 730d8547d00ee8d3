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
import functools
import hashlib
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path

import h5py
import numpy as np

from vismem import __version__, killpoints
from vismem.errors import ArtefactError, BadInput, StaleArtefact, VismemError
from vismem.options import shown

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
    """Refuse to replace an existing artefact unless ``overwrite``, and refuse a place that
    cannot be written; call before any work, so that a stage never computes for nothing."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise BadInput(
            f"{path} already exists. Pass --overwrite to replace it "
            "(the old file stays untouched until the new one is complete)."
        )
    if path.is_dir():
        raise BadInput(f"{path} is a folder, where this stage writes a file; move it away.")
    check_can_write(path.parent)


def check_can_write(folder: Path) -> None:
    """Raise :class:`BadInput` unless files can be created in ``folder`` (or, when it does not
    exist yet, in its nearest existing parent, where it would be created). Asked of the OS
    (access rights, a read-only mount) rather than by writing a probe file, which would change
    the folder's modification time on a run that is then refused."""
    folder = Path(folder)
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise BadInput(
            f"{existing} is a file, not a folder: the workspace (-w) must be a folder or a new "
            "name. Choose another workspace."
        )
    effective = os.access in os.supports_effective_ids
    why = None
    if not os.access(existing, os.W_OK | os.X_OK, effective_ids=effective):
        why = "Permission denied"
    else:
        with contextlib.suppress(OSError):
            if os.statvfs(existing).f_flag & os.ST_RDONLY:
                why = "read-only file system"
    if why:
        raise BadInput(
            f"{existing}: cannot write here ({why}). Fix its permissions or choose a "
            "workspace on a writable disk (-w)."
        )


#: exceptions a damaged HDF5 file raises while it is read (a deleted dataset is a KeyError, an
#: overwritten block an OSError, a mangled attribute a ValueError or TypeError)
_READ_ERRORS = (KeyError, OSError, ValueError, TypeError, IndexError, AttributeError)


class ArtefactFile(h5py.File):
    """An artefact opened for reading: an error of h5py while it is read inside ``with``
    becomes an :class:`ArtefactError` naming the file and the command that remakes it."""

    vismem_maker = ""

    def __exit__(self, exc_type, exc, tb):
        super().__exit__(exc_type, exc, tb)
        if isinstance(exc, OSError) and exc.filename not in (None, str(self.vismem_path)):
            return False  # another file's (the artefact written meanwhile hit a full disk)
        if exc_type is not None and issubclass(exc_type, _READ_ERRORS):
            raise ArtefactError(
                f"{self.vismem_path} is damaged: reading it failed ({type(exc).__name__}: "
                f"{_first_line(exc)}). Remake it with `{self.vismem_maker}` and --overwrite."
            ) from None
        return False


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else "")[:200]


def _uninterrupted(method):
    """Run a callback of HDF5's into Python to its end even when Ctrl-C or SIGTERM arrives
    in it: an exception out of a callback fails HDF5's operation (in a close, its error
    replaced the interrupt), so it is recorded and the callback redone from where it
    started (each is idempotent from its offset); :meth:`_TemporaryFile.check` raises it
    once HDF5 has returned."""

    @functools.wraps(method)
    def run(self, *args):
        start = self.pos
        while True:
            try:
                return method(self, *args)
            except Exception:
                raise
            except BaseException as e:  # KeyboardInterrupt, vismem's Terminated
                self.interrupt = self.interrupt or e
                self.pos = start

    return run


class _TemporaryFile:
    """The temporary file as HDF5 sees it, through h5py's ``fileobj`` driver: a write that
    fails (a full disk, a file-size limit) is recorded and never reaches HDF5.

    HDF5 writes its metadata lazily, from its caches, at moments Python does not see (an
    object being freed, the file closing); a write failing there leaves an object that can
    neither be flushed nor closed, and the interpreter's teardown, flushing it again, ended in
    a segmentation fault (h5py issues 914, 1775, 2160; reproduced here with a file-size
    limit). Here HDF5 only ever sees writes that succeed: after the first failure, writes of
    metadata size are kept in memory (so that what HDF5 reads back is what it wrote: the
    file stays consistent to it until it closes) and larger ones, raw data, are dropped. The
    recorded error is raised by :meth:`check`, between HDF5 calls, where it is an ordinary
    ``OSError``.
    """

    #: writes up to this size are kept after a failure: HDF5's metadata, written entry by
    #: entry (object headers, B-tree nodes, heaps: kilobytes; this driver has no metadata
    #: accumulator nor sieve buffer); larger writes are raw data of a doomed file, dropped
    KEEP_BELOW = 1 << 20

    def __init__(self, tmp: Path, artefact: Path):
        self.artefact = artefact
        self.fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pos = 0
        self.size = 0
        self.error: OSError | None = None
        self.interrupt: BaseException | None = None
        self._kept: list[tuple[int, bytes]] = []  # (offset, bytes) written after the failure

    # -- the file-like interface h5py's fileobj driver calls (seek, tell, read, write,
    # truncate, flush); none of them raises
    @_uninterrupted
    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self.pos, os.SEEK_END: self.size}[whence]
        self.pos = base + offset
        return self.pos

    @_uninterrupted
    def tell(self) -> int:
        return self.pos

    @_uninterrupted
    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            done = 0
            try:
                while done < n:  # a write cut short by the limit fails on its next call
                    done += os.pwrite(self.fd, view[done:], self.pos + done)
            except OSError as e:
                self.error = e
        if self.error is not None and n <= self.KEEP_BELOW:
            self._kept.append((self.pos, bytes(view)))
        self.pos += n
        self.size = max(self.size, self.pos)
        return n

    @_uninterrupted
    def read(self, n: int) -> bytes:
        try:
            out = bytearray(os.pread(self.fd, n, self.pos))
        except OSError as e:
            self.error = self.error or e
            out = bytearray()
        out.extend(bytes(n - len(out)))  # past the end (or dropped): zeros, as HDF5 expects
        for at, blob in self._kept:  # in order: a later write wins
            lo, hi = max(at, self.pos), min(at + len(blob), self.pos + n)
            if lo < hi:
                out[lo - self.pos : hi - self.pos] = blob[lo - at : hi - at]
        self.pos += n
        return bytes(out)

    @_uninterrupted
    def truncate(self, size: int | None = None) -> int:
        size = self.pos if size is None else size
        if self.error is None:
            try:
                os.ftruncate(self.fd, size)
            except OSError as e:
                self.error = e
        self.size = size
        return size

    def flush(self) -> None:
        """HDF5's flush: the bytes are in the OS already; :meth:`sync` makes them durable."""

    # -- vismem's side
    def check(self) -> None:
        """Raise the interrupt that arrived inside HDF5, or the failed write's error, naming
        the artefact, not its temporary file."""
        if self.interrupt is not None:
            raise self.interrupt
        if self.error is not None:
            e = self.error
            raise OSError(e.errno, e.strerror, str(self.artefact)) from None

    def sync(self) -> None:
        if self.error is None:
            try:
                os.fsync(self.fd)
            except OSError as e:  # a delayed allocation failing (NFS, a quota)
                self.error = e
        self.check()

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class ArtefactWriter(h5py.File):
    """An artefact open for writing (what :func:`write_artefact` yields)."""

    vismem_tmp: _TemporaryFile

    def check_written(self) -> None:
        """Raise now what a write met inside HDF5: Ctrl-C or SIGTERM, or a full disk or a
        file-size limit (an ordinary ``OSError`` naming the artefact); without it, that is
        raised when the ``with`` block ends. Writers of large artefacts call it as they go,
        so that a full disk or an interrupt stops them early."""
        self.vismem_tmp.check()


@contextlib.contextmanager
def write_artefact(
    path: Path,
    schema: str,
    *,
    config_yaml: str = "",
    inputs: Mapping[str, Path] | None = None,
    overwrite: bool = False,
) -> Iterator[ArtefactWriter]:
    """Open a temporary HDF5 file to write ``schema`` into, then rename it to ``path``.

    The file is written on disk as it is built (no copy of it is held in memory). On any
    exception inside the ``with`` block, and on a write that failed (a full disk, a file-size
    limit: an ``OSError`` naming ``path``), the temporary file is closed and removed and
    ``path`` is left exactly as it was.
    """
    if schema not in SCHEMAS:
        raise ValueError(f"unknown schema {schema}")
    path = Path(path)
    check_writable(path, overwrite)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    input_hashes = {name: file_sha256(Path(p)) for name, p in (inputs or {}).items()}
    raw = f = None
    try:
        raw = _TemporaryFile(tmp, path)
        f = ArtefactWriter(raw, "w")
        f.vismem_tmp = raw
        f.attrs["schema"] = schema
        f.attrs["schema_version"] = SCHEMAS[schema][0]
        f.attrs["vismem_version"] = __version__
        f.attrs["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        f.attrs["config_yaml"] = config_yaml
        f.attrs["config_sha256"] = text_sha256(config_yaml)
        f.attrs["inputs_sha256"] = json.dumps(input_hashes, sort_keys=True)
        f.attrs["command"] = command_line
        yield f
        done, f = f, None
        done.close()  # HDF5 writes its cached metadata here
        raw.sync()
        raw.close()
        killpoints.reached("before-rename")
        os.replace(tmp, path)
    except BaseException as e:
        if f is not None:
            with contextlib.suppress(Exception):
                f.close()
        if raw is not None:
            raw.close()
        with contextlib.suppress(OSError):
            tmp.unlink()
        if raw is not None and isinstance(e, Exception) and not isinstance(e, VismemError):
            # what failed after the disk did (HDF5 reading back a dropped block) is a
            # consequence: the full disk (or the interrupt) is the cause
            raw.check()
        raise


def open_artefact(path: Path, schema: str) -> h5py.File:
    """Open ``path`` read-only after checking it is a ``schema`` artefact of a known version."""
    path = Path(path)
    version, maker = SCHEMAS[schema]
    if not path.exists():
        raise ArtefactError(f"{path} does not exist. Make it first with `{maker}`.")
    if not path.is_file():
        raise ArtefactError(f"{path} is not a file; remove it and make it with `{maker}`.")
    try:
        f = ArtefactFile(path, "r")
    except OSError as e:
        raise ArtefactError(
            f"{path} is not a readable HDF5 file ({_first_line(e)}). Remake it with `{maker}` "
            "and --overwrite."
        ) from None
    f.vismem_path, f.vismem_maker = path, maker
    try:
        found = f.attrs.get("schema")
        found_version = f.attrs.get("schema_version")
    except _READ_ERRORS as e:
        f.close()
        raise ArtefactError(
            f"{path} is damaged: its header cannot be read ({_first_line(e)}). Remake it with "
            f"`{maker}` and --overwrite."
        ) from None
    found, found_version = (
        v.item() if isinstance(v, np.generic) else v for v in (found, found_version)
    )
    if isinstance(found, bytes):
        found = found.decode("utf-8", "replace")
    if found != schema:
        f.close()
        raise ArtefactError(
            f"{path} has schema {shown(found)}, expected {schema!r}. "
            f"It is not the file this stage reads; make it with `{maker}`."
        )
    if not _is_version(found_version, version):
        f.close()
        raise ArtefactError(
            f"{path} is a {schema} artefact of version {shown(found_version)}, but this vismem "
            f"({__version__}) reads version {version}. Remake it with `{maker}` and --overwrite."
        )
    return f


def _is_version(found, version: int) -> bool:
    return isinstance(found, int) and not isinstance(found, bool) and found == version


_hash_cache: dict[tuple, str] = {}


def _cached_sha256(path: Path) -> str:
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino)
    if key not in _hash_cache:
        _hash_cache[key] = file_sha256(path)
    return _hash_cache[key]


def check_inputs(path: Path, schema: str, inputs: Mapping[str, Path]) -> None:
    """Refuse ``path`` when an input it recorded (by sha256) is no longer the file in the
    workspace: using it would mix results of two different inputs. Every stage reports a
    stale artefact this same way, naming the command that remakes it."""
    path = Path(path)
    _, maker = SCHEMAS[schema]
    with open_artefact(path, schema) as f:
        recorded = json.loads(str(f.attrs.get("inputs_sha256", "{}")) or "{}")
    if not isinstance(recorded, dict):
        recorded = {}
    for name, p in inputs.items():
        p = Path(p)
        if name in recorded and p.is_file() and recorded[name] != _cached_sha256(p):
            raise StaleArtefact(
                f"{path} is stale: it was made from another {p.name} than the one now at {p} "
                f"(rebuilt since). Remake it with `{maker}` and --overwrite."
            )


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
