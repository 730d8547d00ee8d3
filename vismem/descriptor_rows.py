"""A base's descriptors left on disk and read in place, for bases that do not fit in memory.

HDF5 stores a contiguous, uncompressed dataset as one run of bytes at a known offset of its
file (``Dataset.id.get_offset()``), so its rows can be read without HDF5 and without reading
the rest. Two access patterns need it:

- :meth:`DescriptorRows.take`: a few scattered rows (``index.rerank``'s candidates), through a
  memory map whose pages are released after each block of rows;
- :meth:`DescriptorRows.blocks`: every row, a block at a time, into one reused buffer with
  ``pread`` (an exact search over a base larger than memory): the resident set holds one
  block, whatever the base; the OS page cache keeps what it can, and evicts it under pressure
  as it would any clean file page.
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from vismem.errors import BadInput

#: what the rows may hold: float descriptors, or packed binary ones
ROW_DTYPES = (np.dtype("<f4"), np.dtype("u1"))


class DescriptorRows:
    """Descriptors in contiguous uncompressed arrays of one file (one segment an image, as
    features.h5 stores them, or index.h5's single ``descriptors``), read row by row.

    :meth:`take` maps the file, copies out only the rows asked for and releases their pages
    (``MADV_DONTNEED``), so the resident set holds at most a block of them, never the base;
    ``rows_read`` counts the rows read so far, by either method.
    """

    #: rows read between two releases of the mapped pages (bounds the resident set a query
    #: adds: ~70 MB)
    block_rows = 1024

    def __init__(self, path: Path, offsets, counts, dim: int, dtype="<f4"):
        self.path = Path(path)
        self.dim = int(dim)
        self.dtype = np.dtype(dtype)
        self.row_bytes = self.dtype.itemsize * self.dim
        self.offsets = np.asarray(offsets, np.int64)
        #: global row of each segment's first row
        self.starts = np.concatenate([[0], np.cumsum(np.asarray(counts, np.int64))])
        self.rows_read = 0
        self._file = None
        self._map = None

    def __len__(self) -> int:
        return int(self.starts[-1])

    @property
    def nbytes(self) -> int:
        return len(self) * self.row_bytes

    @classmethod
    def from_hdf5(
        cls, path: Path, datasets: list[str], *, purpose: str = "index.rerank"
    ) -> DescriptorRows:
        """The rows of ``datasets`` (each an (n, D) float32 or uint8 array of ``path``), end
        to end; ``purpose`` names what needs them in place, for the error."""
        import h5py

        offsets, counts, dims, dtypes = [], [], set(), set()
        with h5py.File(path, "r") as f:
            for name in datasets:
                ds = f[name]
                n = ds.shape[0] if ds.ndim == 2 else -1
                if n and (ds.ndim != 2 or ds.dtype not in ROW_DTYPES or ds.chunks is not None):
                    raise BadInput(
                        f"{path}: {name} is not a contiguous, uncompressed (n, D) float32 or "
                        f"uint8 array, so its rows cannot be read in place for {purpose}: "
                        "remake it with this vismem (vismem build-graph, vismem index)."
                    )
                off = ds.id.get_offset() if n else None
                if n and off is None:
                    raise BadInput(f"{path}: {name} has no data on disk ({purpose}).")
                offsets.append(off or 0)
                counts.append(n)
                if n:
                    dims.add(ds.shape[1])
                    dtypes.add(ds.dtype)
        if len(dims) > 1 or len(dtypes) > 1:
            raise BadInput(f"{path}: descriptors of different sizes or types ({purpose}).")
        return cls(
            path,
            offsets,
            counts,
            dims.pop() if dims else 128,
            dtypes.pop() if dtypes else "<f4",
        )

    # -- scattered rows ------------------------------------------------------------------

    def _open(self) -> mmap.mmap:
        if self._map is None:
            self._file = open(self.path, "rb")  # noqa: SIM115 (kept open with the map)
            self._map = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
            # candidates are scattered: no read-around of neighbouring pages on a cold cache
            self._map.madvise(mmap.MADV_RANDOM)
        return self._map

    def take(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), D): the descriptors of these global rows."""
        rows = np.asarray(rows, np.int64).ravel()
        if rows.size and (rows.min() < 0 or rows.max() >= len(self)):
            raise IndexError("descriptor row out of range")
        uniq, back = np.unique(rows, return_inverse=True)  # in file order, each row once
        seg = np.searchsorted(self.starts, uniq, side="right") - 1
        at = self.offsets[seg] + (uniq - self.starts[seg]) * self.row_bytes
        mm = self._open()
        # one byte-strided view of whole rows: rows start at any byte (HDF5 aligns nothing)
        view = np.ndarray((len(mm) - self.row_bytes + 1,), np.dtype((np.void, self.row_bytes)),
                          buffer=mm, strides=(1,))  # fmt: skip
        got = np.empty(len(uniq), view.dtype)
        # a block of rows at a time, its pages released after it: a fault maps the cached
        # pages around it too (the kernel's fault-around, up to 64 kB a fault, whatever
        # MADV_RANDOM says), so the mapped set grows by up to 68 kB a row until released
        for s in range(0, len(uniq), self.block_rows):
            got[s : s + self.block_rows] = view[at[s : s + self.block_rows]]
            self._release()
        del view
        self.rows_read += len(uniq)
        return got.view(self.dtype).reshape(-1, self.dim)[back]

    def _release(self) -> None:
        """Drop the mapped pages from the resident set (the OS page cache may keep them): what
        a query touched is not held after it. The whole mapping, not the rows' span: a fault
        also maps the cached pages around it (the kernel's fault-around), and the walk over
        unmapped page tables costs next to nothing."""
        self._map.madvise(mmap.MADV_DONTNEED)

    # -- every row, in order -------------------------------------------------------------

    def blocks(self, rows_per_block: int) -> Iterator[tuple[int, np.ndarray]]:
        """(first global row, (m, D) block) for every run of ``rows_per_block`` rows (the
        last one shorter), in order, across segments. The block is one buffer, overwritten
        by the next: use it before asking for the next."""
        n = len(self)
        buf = np.empty((min(max(1, rows_per_block), max(n, 1)), self.dim), self.dtype)
        raw = memoryview(buf.reshape(-1).view(np.uint8))
        fd = os.open(self.path, os.O_RDONLY)
        try:
            # the whole file is read in order: let the kernel read ahead
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_SEQUENTIAL)
            seg = 0
            for r0 in range(0, n, len(buf)):
                m = min(len(buf), n - r0)
                filled = 0  # rows of the block filled so far
                while filled < m:
                    row = r0 + filled
                    while self.starts[seg + 1] <= row:  # skip to the segment holding `row`
                        seg += 1
                    take = int(min(m - filled, self.starts[seg + 1] - row))
                    at = int(self.offsets[seg] + (row - self.starts[seg]) * self.row_bytes)
                    self._pread_into(
                        fd, raw[filled * self.row_bytes :][: take * self.row_bytes], at
                    )
                    filled += take
                self.rows_read += m
                yield r0, buf[:m]
        finally:
            os.close(fd)

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._file.close()
            self._map = self._file = None

    def _pread_into(self, fd: int, out: memoryview, offset: int) -> None:
        """Fill ``out`` from ``fd`` at ``offset`` (pread may return fewer bytes than asked)."""
        done = 0
        while done < len(out):
            got = os.preadv(fd, [out[done:]], offset + done)
            if got == 0:
                raise BadInput(
                    f"{self.path} ends at byte {offset + done}, inside its descriptors: the "
                    "file is truncated or was changed after it was opened; remake it."
                )
            done += got
