"""What the reliability tests share: running the real CLI in a subprocess, hashing a
workspace, and the small broken inputs the cases feed it."""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path

import cv2
import numpy as np

#: run in the child before vismem: a file-size limit must make writes fail with EFBIG rather
#: than kill the child with SIGXFSZ (vismem ignores it too, but only once its CLI runs)
_PRELUDE = (
    "import resource, signal, sys, os\n"
    "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
    "lim = os.environ.pop('VISMEM_TEST_FSIZE', '')\n"
    "if lim: resource.setrlimit(resource.RLIMIT_FSIZE, (int(lim), int(lim)))\n"
    "sys.argv = ['vismem', *sys.argv[1:]]\n"
    "from vismem.cli.main import main\n"
    "main()\n"
)


def vismem(
    *args,
    env: dict | None = None,
    fsize: int | None = None,
    as_nobody: bool = False,
    timeout: float = 300,
    cwd: Path | None = None,
) -> subprocess.CompletedProcess:
    """``vismem ARGS`` in a subprocess (stdout and stderr captured as text)."""
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", **(env or {})}
    if fsize is not None:
        full_env["VISMEM_TEST_FSIZE"] = str(fsize)
    cmd = [sys.executable, "-c", _PRELUDE, *(os.fsdecode(a) if isinstance(a, bytes) else str(a)
                                             for a in args)]  # fmt: skip
    if as_nobody:
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
        full_env["HOME"] = tempfile.gettempdir()
        full_env["MPLCONFIGDIR"] = tempfile.mkdtemp()
        os.chmod(full_env["MPLCONFIGDIR"], 0o777)
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=full_env, cwd=cwd,
        errors="backslashreplace", preexec_fn=_default_sigint,
    )  # fmt: skip


def _default_sigint() -> None:
    """In the child, before exec: Ctrl-C's default disposition. A test runner started as a
    background job of a non-interactive shell (``cmd &``, as CI scripts do) inherits SIGINT
    ignored, and Python then never turns SIGINT into KeyboardInterrupt: the Ctrl-C tests
    would test the shell, not vismem."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def flat(text: str) -> str:
    """Error paragraphs are wrapped for the terminal; compare them unwrapped."""
    return " ".join(text.split())


def tree_hashes(root: Path) -> dict[str, str]:
    """Relative path → sha256 of every file under ``root`` (folders as "dir")."""
    out = {}
    if not root.exists():
        return out
    for p in sorted(root.rglob("*")):
        rel = os.fsdecode(p.relative_to(root))
        if p.name == ".vismem.lock":
            # never opened: closing any descriptor of a file drops the POSIX locks this
            # process holds on it (the tests hold the workspace lock meanwhile)
            out[rel] = f"lock of {p.stat().st_size} bytes"
        else:
            out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def copy_workspace(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def encoded(image: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def textured(seed: int = 0, h: int = 120, w: int = 160) -> np.ndarray:
    r = np.random.default_rng(seed)
    small = r.integers(0, 256, size=(h // 8, w // 8)).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)


def png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header announces ``width`` x ``height`` pixels, with almost no data."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        body = tag + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 16))
        + chunk(b"IEND", b"")
    )


def can_drop_privileges() -> bool:
    """Root ignores permission bits: a read-only workspace is tested as user nobody."""
    return os.geteuid() == 0 and shutil.which("setpriv") is not None


@functools.cache
def nobody_cannot_run_vismem() -> str:
    """Why user nobody cannot run vismem from this checkout ("" when it can). A clone under
    a private folder (``mktemp -d`` makes it 0700) hides the editable install from nobody, and
    running as root the permission cases can then be tested neither way."""
    cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups",
           sys.executable, "-c", "import vismem.cli.main"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HOME": "/"})
    if proc.returncode == 0:
        return ""
    last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
    return (
        f"running as root, and user nobody (uid 65534) cannot import vismem from {Path.cwd()} "
        f"({last}): the checkout or its venv is under a folder nobody cannot read, so "
        "permission bits cannot be tested here"
    )
