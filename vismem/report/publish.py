"""Where the report goes: a folder replaced as a whole and atomically. The report is built
in a temporary folder beside its destination and renamed into place, so an interrupted build
leaves the previous report (or none)."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from vismem import killpoints
from vismem.errors import BadInput

MARKER = ".vismem-report"


def check_out(out: Path, overwrite: bool) -> None:
    """Refuse to replace something that is not a vismem report, or a report without
    ``overwrite``."""
    if out.exists() and not out.is_dir():
        raise BadInput(f"{out} exists and is not a folder: --out expects a folder for the report.")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not (out / MARKER).exists():
        raise BadInput(
            f"{out} is a non-empty folder that is not a vismem report (it has no {MARKER} "
            "file); the report replaces its whole output folder, so give an empty or new "
            "folder with --out."
        )
    if not overwrite:
        raise BadInput(
            f"{out} already holds a report. Pass --overwrite to replace it (the old report "
            "stays untouched until the new one is complete)."
        )


def _publish(tmp: Path, out: Path) -> None:
    """Rename the finished ``tmp`` folder to ``out``, replacing an older report."""
    if out.exists():
        old = out.with_name(f".{out.name}.{os.getpid()}.old")
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(old, out)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


@contextlib.contextmanager
def building(out: Path) -> Iterator[Path]:
    """A fresh temporary folder beside ``out`` to build the report in, renamed to ``out`` when
    the block ends without an error and removed otherwise."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        (tmp / MARKER).write_text("vismem report: this whole folder is replaced by the next one\n")
        killpoints.reached("before-rename")
        _publish(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
