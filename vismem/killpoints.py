"""Deterministic interruption points, for the tests that kill a stage in the middle.

``VISMEM_KILL_AT=NAME[:N[:SIGNAL]]`` in the environment makes the process send itself
SIGNAL (KILL, TERM or INT; default KILL) the N-th time (default 1) it reaches the point
``NAME``: ``before-rename`` (an artefact or report is
complete in its temporary file, not yet renamed into place) and ``checkpoint-chunk``
(build-graph has just saved a chunk of verified pairs). Unset, :func:`reached` does nothing.
A kill at a named point makes "the previous artefact is intact, the next run succeeds" a
test that fails for a reason, instead of a race with a timer.
"""

from __future__ import annotations

import os
import signal
from collections import Counter

_counts: Counter = Counter()


def reached(name: str) -> None:
    spec = os.environ.get("VISMEM_KILL_AT")
    if not spec:
        return
    target, nth, sig = (spec.split(":") + ["", ""])[:3]
    if target != name:
        return
    _counts[name] += 1
    if _counts[name] == int(nth or 1):
        os.kill(os.getpid(), getattr(signal, f"SIG{sig or 'KILL'}"))
