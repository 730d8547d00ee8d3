"""The one place that decides what a failure is: bad input or environment (exit 2), the task
(exit 1), or a bug in vismem (exit 3).

The library raises :class:`~vismem.errors.VismemError` for what it checks itself; everything
else that escapes a stage goes through :func:`classify`. An error of the operating system (a
permission, a full disk, a file where a folder is expected, too many open files, a file-size
limit) is the environment's, not vismem's: it becomes a :class:`BadInput` whose one paragraph
names the path and what to do. Only what is left is reported as a bug.
"""

from __future__ import annotations

import errno
import re

from vismem.errors import BadInput, VismemError

#: errno → what it means for the user and what to do
_OS_ADVICE = {
    errno.EACCES: "permission denied: fix the permissions, or choose another workspace (-w)",
    errno.EPERM: "operation not permitted: fix the permissions, or choose another workspace (-w)",
    errno.EROFS: "the file system is read-only: choose a workspace on a writable disk (-w)",
    errno.ENOSPC: "no space left on the device: free some space, or choose a workspace on "
    "another disk (-w); nothing half-written was left behind",
    errno.EDQUOT: "disk quota exceeded: free some space, or choose a workspace on another "
    "disk (-w); nothing half-written was left behind",
    errno.EFBIG: "file too large for the file system or for this shell's file-size limit "
    "(ulimit -f): raise the limit or choose another disk; nothing half-written was left behind",
    errno.EEXIST: "already exists: remove it or choose another name",
    errno.ENOTDIR: "a part of this path is a file where a folder is expected: choose another path",
    errno.EISDIR: "is a folder where a file is expected: move it away or choose another path",
    errno.ENOENT: "does not exist (it may have been removed while vismem ran)",
    errno.EMFILE: "too many open files: raise the limit (ulimit -n), or give build-graph fewer "
    "--jobs",
    errno.ENFILE: "too many open files on this machine: close some programs, or give "
    "build-graph fewer --jobs",
    errno.ENAMETOOLONG: "the file name is too long: choose a shorter workspace path",
    errno.ENOMEM: "out of memory: close other programs, or give build-graph fewer --jobs",
    errno.EIO: "input/output error of the disk: check the disk, or choose another workspace",
}

#: HDF5 wraps the OS error of a failed write in its own message: "... errno = 28, ..."
_HDF5_ERRNO = re.compile(r"errno = (\d+)")


def os_error_code(e: OSError) -> int | None:
    """The errno of ``e``, also when HDF5 only quotes it in its message."""
    if e.errno:
        return e.errno
    m = _HDF5_ERRNO.search(str(e))
    return int(m.group(1)) if m else None


def _culprit(e: OSError) -> str:
    names = [n for n in (e.filename, e.filename2) if n]
    if names:
        from vismem.imageio import printable

        return " -> ".join(printable(n) for n in names)
    m = re.search(r"name = '([^']+)'", str(e))  # HDF5 quotes the file it failed on
    return m.group(1) if m else ""


def classify(exc: BaseException) -> VismemError | None:
    """The :class:`VismemError` that ``exc`` stands for, or None when it is a bug."""
    if isinstance(exc, VismemError):
        return exc
    if isinstance(exc, MemoryError):
        return BadInput(
            "out of memory: the input is too large for this machine's memory; close other "
            "programs, use smaller images, or give build-graph fewer --jobs."
        )
    if isinstance(exc, RecursionError):
        return None
    if isinstance(exc, OSError):
        code = os_error_code(exc)
        if code in _OS_ADVICE:
            where = _culprit(exc)
            return BadInput(f"{where + ': ' if where else ''}{_OS_ADVICE[code]}.")
    return None
