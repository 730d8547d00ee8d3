"""The workspace lock: one writing stage at a time per workspace.

Every stage that writes into a workspace holds an OS file lock (POSIX record locks,
``fcntl.lockf``) on ``WS/.vismem.lock`` while it runs: exclusive for capture-base,
build-graph and index, whose outputs every other stage reads; shared for plan-path,
servo-sim and report, which also lock each output they write (a byte of the lock file per
output), so that runs of different tasks can proceed side by side. A conflicting writer
fails at once with a :class:`~vismem.errors.BadInput` naming the holder's pid and command,
instead of both renaming their results into place. The OS drops the lock when its process
dies (``kill -9`` included), so a lock is never stale. The holder is found in the
kernel's table of locks (``/proc/locks``), so taking the lock writes nothing: the lock
file stays empty and a refused run leaves the workspace's files and times untouched.

Holding the lock also makes every temporary file of the workspace an orphan of
a dead run (no other writer can be live), so they are removed when it is taken.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

from vismem.errors import BadInput
from vismem.log import logger

LOCK_NAME = ".vismem.lock"

#: this process's open locks: workspace → (fd, depth); a stage calling another (build-graph
#: ingesting a folder as capture-base) takes the lock again without blocking on itself
_held: dict[Path, list[int]] = {}

#: temporary names of the writers: artefacts and the report (``.NAME.PID.tmp``), the report's
#: replaced folder (``.NAME.PID.old``), build-graph's checkpoint chunks and key
_TMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.(?:tmp|old)$")
_CHUNK_TMP = re.compile(r"^\.(?:chunk_\d+\.tmp\.npz|key\.tmp)$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(root: Path, checkpoints: bool = True) -> list[Path]:
    """Remove the temporary files and folders that dead runs left in the workspace ``root``
    (call with the lock held; build-graph's checkpoint temporaries, which carry no pid, only
    with it held exclusively); returns what was removed."""
    removed = []
    folders = [root, root / "paths", root / "graph.partial"]
    runs = root / "runs"
    if runs.is_dir():
        folders += [p for p in runs.iterdir() if p.is_dir()]
    for folder in folders:
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            m = _TMP.match(p.name)
            stale = (m is not None and not _alive(int(m["pid"]))) or (
                checkpoints and folder.name == "graph.partial" and _CHUNK_TMP.match(p.name)
            )
            if not stale:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
            removed.append(p)
    for p in removed:
        logger.info("removed %s, left by an interrupted run", p)
    return removed


def _holder(path: Path, offset: int | None = None) -> str:
    """ "pid N: its command line" of another process holding a lock on ``path`` (on the byte
    ``offset``, when given) from the kernel's table (Linux), else "another process"."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        st = path.stat()
        for line in Path("/proc/locks").read_text().splitlines():
            fields = line.split()
            if "POSIX" not in fields or "->" in fields:
                continue
            pid, dev_inode, first, last = fields[-4], fields[-3], fields[-2], fields[-1]
            if int(dev_inode.rsplit(":", 1)[1]) != st.st_ino or int(pid) == os.getpid():
                continue
            if offset is not None and not (
                int(first) <= offset and (last == "EOF" or offset <= int(last))
            ):
                continue
            raw = Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0")
            words = [w.decode("utf-8", "backslashreplace") for w in raw.split(b"\0")]
            return f"pid {pid}: {_command_of(words)}"
    return "another process"


def _command_of(words: list[str]) -> str:
    """A process's command line as the user typed it: ``vismem ...`` rather than the Python
    interpreter running the entry point."""
    for k, w in enumerate(words):
        if Path(w).name == "vismem" or (w == "-m" and words[k + 1 : k + 2] == ["vismem"]):
            rest = words[k + 1 :] if w != "-m" else words[k + 2 :]
            return " ".join(["vismem", *rest])
    return " ".join(words)[:300]


@contextlib.contextmanager
def workspace_lock(workspace: Path, *, shared: bool = False) -> Iterator[Path]:
    """Hold the workspace's lock (creating the workspace folder when needed) for the ``with``
    block: exclusive for the stages that write what every other stage reads (the base, the
    features, the graph, the index), ``shared`` for those that write their own outputs only
    (a task's path, its runs, a report), which then :func:`claim` each output. A workspace
    folder created here and left holding nothing but the lock file (the stage failed before
    writing) is removed again, so a refused run leaves no trace."""
    from vismem import artefacts

    root = Path(workspace)
    key = root.resolve()
    if key in _held:
        _held[key][1] += 1
        try:
            yield root
        finally:
            _held[key][1] -= 1
        return
    artefacts.check_can_write(root)
    created = not root.exists()
    root.mkdir(parents=True, exist_ok=True)
    lock = root / LOCK_NAME
    fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        # POSIX record locks: byte 0 is the workspace (shared or, with every byte,
        # exclusive); the bytes after it are the outputs of the shared stages
        if shared:
            fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB, 1, 0)
        else:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 0, 0)
    except OSError as e:
        os.close(fd)
        if e.errno not in (errno.EACCES, errno.EAGAIN):
            raise
        raise BadInput(
            f"{root} is in use by another vismem run ({_holder(lock)}), which holds "
            f"{lock}. Wait for it to finish, or use another workspace (-w)."
        ) from None
    _held[key] = [fd, 1]
    try:
        remove_stale_temporaries(root, checkpoints=not shared)
        yield root
    finally:
        del _held[key]
        os.close(fd)  # releases every lock of this process on the file
        if created:
            with contextlib.suppress(OSError):
                if [p.name for p in root.iterdir()] == [LOCK_NAME]:
                    lock.unlink()
                    root.rmdir()


def claim(workspace: Path, output: Path) -> None:
    """Under a shared :func:`workspace_lock`, take ``output`` (a file or folder the stage will
    write) for this run alone: two runs writing the same task's path, say, cannot both rename
    theirs into place, while runs of different tasks proceed side by side."""
    key = Path(workspace).resolve()
    fd = _held[key][0]
    rel = os.fsencode(os.path.relpath(Path(output).resolve(), key))
    offset = 1 + int.from_bytes(hashlib.sha256(rel).digest()[:5], "big")
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, offset)
    except OSError as e:
        if e.errno not in (errno.EACCES, errno.EAGAIN):
            raise
        lock = Path(workspace) / LOCK_NAME
        raise BadInput(
            f"{output} is being written by another vismem run ({_holder(lock, offset)}). Wait "
            "for it to finish, or choose another task name."
        ) from None


def locks_workspace(fn=None, *, shared: bool = False):
    """Decorate a stage's ``run``: it holds the lock of its ``workspace`` argument while it
    runs (``shared``: see :func:`workspace_lock`)."""
    import functools
    import inspect

    def decorate(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def stage(*args, **kwargs):
            ws = signature.bind(*args, **kwargs).arguments["workspace"]
            with workspace_lock(ws, shared=shared):
                return fn(*args, **kwargs)

        return stage

    return decorate(fn) if fn is not None else decorate
