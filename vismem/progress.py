"""Progress bars for long loops: tqdm on stderr, silenced by the CLI's -q and --json."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")

_enabled = True


def set_enabled(enabled: bool) -> None:
    """Turn every vismem progress bar on or off (the CLI calls this once)."""
    global _enabled
    _enabled = enabled


def progress(iterable: Iterable[T], desc: str, total: int | None = None) -> Iterable[T]:
    """``iterable`` in a tqdm bar shown after one second, on a terminal only (not in CI logs)."""
    return tqdm(
        iterable,
        desc=desc,
        total=total,
        disable=None if _enabled else True,
        delay=1.0,
        leave=False,
        unit="it",
    )


def bar(desc: str, total: int | None = None) -> tqdm:
    """A manual tqdm bar (``update``/``close``) with the same settings."""
    return tqdm(desc=desc, total=total, disable=None if _enabled else True, delay=1.0, leave=False)
