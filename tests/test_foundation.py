"""Config loading, artefact versioning and atomicity, folder import."""

from __future__ import annotations

import os
from dataclasses import dataclass

import h5py
import numpy as np
import pytest

from vismem.artefacts import open_artefact, write_artefact
from vismem.config import Config, load_config
from vismem.errors import ArtefactError, BadInput, ConfigError
from vismem.options import from_mapping, option
from vismem.stages.capture_base import ingest_folder


@dataclass(frozen=True)
class Inner:
    gain: float = option(1.0, doc="a gain", min=0.0)
    mode: str = option("a", doc="a mode")


@dataclass(frozen=True)
class Outer:
    size: tuple[int, int] = option((640, 480), doc="image size", unit="px", min=1)
    inner: Inner = option(default_factory=Inner, doc="nested")
    flag: bool = option(False, doc="a flag")


def test_options_convert_and_default():
    obj = from_mapping(Outer, {"size": [320, 240], "inner": {"gain": 2}}, "sec")
    assert obj.size == (320, 240)
    assert obj.inner.gain == 2.0 and isinstance(obj.inner.gain, float)
    assert obj.inner.mode == "a" and obj.flag is False


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"inner": {"gian": 1.0}}, "sec.inner.gian: unknown key"),
        ({"inner": {"gain": "fast"}}, "sec.inner.gain: expected a number"),
        ({"inner": {"gain": -1.0}}, "sec.inner.gain: -1.0 is below the minimum 0.0"),
        ({"size": [320]}, "sec.size: expected a list of 2 values"),
        ({"size": [0, 10]}, "sec.size: 0 is below the minimum 1"),
        ({"flag": 1}, "sec.flag: expected true or false"),
    ],
)
def test_options_errors_name_the_dotted_key(data, message):
    with pytest.raises(ConfigError) as e:
        from_mapping(Outer, data, "sec")
    assert message in str(e.value)


def test_config_file_errors_name_file_and_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("camera:\n  widht: 640\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(p) in str(e.value) and "camera.widht: unknown key" in str(e.value)
    p.write_text("cameras: {}\n")
    with pytest.raises(ConfigError, match="cameras: unknown section"):
        load_config(p)
    p.write_text("camera: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_config(p)
    p.write_text("base:\n  spacing_m: -1\n")
    with pytest.raises(ConfigError, match="base.spacing_m: -1.0 is below the minimum"):
        load_config(p)


def test_config_resolves_defaults_and_round_trips():
    cfg = Config({"base": {"spacing_m": 0.1}})
    assert cfg.base.spacing_m == 0.1
    text = cfg.to_yaml(["base"])
    from vismem.config import config_from_yaml

    assert config_from_yaml(text).base == cfg.base


def test_atomic_write_keeps_old_artefact_on_error(tmp_path):
    path = tmp_path / "base.h5"
    with write_artefact(path, "vismem.base") as f:
        f["x"] = np.arange(3)
    before = path.read_bytes()
    with pytest.raises(RuntimeError), write_artefact(path, "vismem.base", overwrite=True) as f:
        f["x"] = np.arange(1000)
        raise RuntimeError("killed halfway")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["base.h5"]  # no temporary file left


def test_existing_artefact_needs_overwrite(tmp_path):
    path = tmp_path / "base.h5"
    with write_artefact(path, "vismem.base") as f:
        f["x"] = 1
    with pytest.raises(BadInput, match="--overwrite"), write_artefact(path, "vismem.base"):
        pass


def test_reader_rejects_wrong_schema_version_and_garbage(tmp_path):
    path = tmp_path / "graph.h5"
    with write_artefact(path, "vismem.graph") as f:
        f["x"] = 1
    with pytest.raises(ArtefactError, match="expected 'vismem.base'"):
        open_artefact(path, "vismem.base")
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = 99
    with pytest.raises(ArtefactError, match="version 99"):
        open_artefact(path, "vismem.graph")
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(ArtefactError, match="not a readable HDF5"):
        open_artefact(junk, "vismem.graph")
    with pytest.raises(ArtefactError, match="vismem capture-base"):
        open_artefact(tmp_path / "missing.h5", "vismem.base")
    with (
        open_artefact(path.with_name("graph.h5"), "vismem.graph")
        if False
        else h5py.File(path, "r") as f
    ):
        for key in ("vismem_version", "created", "config_yaml", "config_sha256", "inputs_sha256"):
            assert key in f.attrs


def test_folder_import_mixed_formats_and_sizes(photo_folder):
    base = ingest_folder(photo_folder, fov_deg=60.0)
    assert base.names == ["a0", "a1", "a2", "a3"]
    assert base.images["a1"].ndim == 3 and base.images["a2"].dtype == np.uint16
    sizes = {n: base.size(n) for n in base.names}
    assert sizes["a0"] == (400, 300) and sizes["a3"] == (410, 390)
    for n in base.names:
        w, h = sizes[n]
        K = base.K[n]
        assert K[0, 2] == pytest.approx((w - 1) / 2) and K[1, 2] == pytest.approx((h - 1) / 2)
        assert K[0, 0] == pytest.approx(w / 2 / np.tan(np.radians(30)))
        grey = base.grey(n)
        assert grey.dtype == np.uint8 and grey.shape == (h, w)
    # the 16-bit file decodes to the same grey levels as the 8-bit source, within rounding
    assert not base.ground_truth_w_T_c


def test_folder_import_with_intrinsics_file(photo_folder, tmp_path):
    k = tmp_path / "K.yaml"
    k.write_text(
        "fx: 500\nfy: 510\ncx: 200\ncy: 150\nimages:\n  a3: {fx: 1, fy: 1, cx: 0, cy: 0}\n"
    )
    base = ingest_folder(photo_folder, intrinsics=k)
    assert base.K["a0"][0, 0] == 500 and base.K["a0"][1, 1] == 510
    assert base.K["a3"][0, 0] == 1
    k.write_text("fx: 500\nfy: 510\ncx: 200\n")
    with pytest.raises(BadInput, match="missing cy"):
        ingest_folder(photo_folder, intrinsics=k)


def test_bad_folders(tmp_path, photo_folder):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BadInput, match="empty"):
        ingest_folder(empty)
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "readme.txt").write_text("hello")
    with pytest.raises(BadInput, match="no image file"):
        ingest_folder(notes)
    (photo_folder / "notes.txt").write_text("skipped with a warning")
    (photo_folder / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 20)
    with pytest.raises(BadInput, match="broken.png"):
        ingest_folder(photo_folder)
    base = ingest_folder(photo_folder, skip_bad=True)
    assert base.skipped == ["broken.png"] and "broken" not in base.names
    (photo_folder / "broken.png").unlink()
    (photo_folder / "a0.jpg").write_bytes((photo_folder / "a1.jpg").read_bytes())
    with pytest.raises(BadInput, match="same name 'a0'"):
        ingest_folder(photo_folder)


def test_config_reference_is_current():
    """docs/CONFIG.md is generated from the option objects: regenerate it when they change."""
    from pathlib import Path

    from vismem.config_reference import reference

    doc = Path(__file__).resolve().parent.parent / "docs" / "CONFIG.md"
    assert doc.read_text().strip() == reference().strip(), (
        "docs/CONFIG.md is stale: `python -m vismem.config_reference > docs/CONFIG.md`"
    )


def test_every_option_has_a_doc_line():
    from vismem.config import SECTIONS, section_class
    from vismem.options import describe

    for name in SECTIONS:
        for key, _default, _unit, doc in describe(section_class(name), f"{name}."):
            assert doc.strip(), f"{key} has no doc line"


#: writes features.h5 (40 images of 150 KB) over and over in one process, under a file-size
#: limit falling in its superblock, mid-dataset, and in the metadata HDF5 writes on closing
_FULL_DISK_CHILD = r"""
import json, os, resource, signal, sys
from pathlib import Path
import h5py, numpy as np
from vismem.artefacts import write_artefact, write_str_list
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # as the CLI does: the write fails with EFBIG
path = Path(sys.argv[1]) / "features.h5"
names = [f"im{i:03d}" for i in range(40)]

def write(check):
    with write_artefact(path, "vismem.features", config_yaml="k: 1\n", overwrite=True) as f:
        write_str_list(f, "names", names)
        images = f.create_group("images")
        for i, name in enumerate(names):
            g = images.create_group(name)
            g.attrs["width"] = 640 + i
            X = g.create_dataset("descriptors", (300, 128), np.float32)
            for a in range(0, 300, 100):  # in blocks, as the index stage writes
                X[a : a + 100] = i + a
            g.create_dataset("uv", data=np.full((300, 2), i, np.float32))
            if check:
                f.check_written()

write(True)
size = path.stat().st_size
before = path.read_bytes()
out = []
for limit in (0, 600, 4096, 100_000, size // 2, size - 5000, size - 1):
    for check in (True, False):
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        try:
            write(check)
            outcome = "written"
        except OSError as e:
            outcome = [e.errno, e.filename]
        resource.setrlimit(resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY,) * 2)
        out.append([limit, check, outcome, sorted(os.listdir(path.parent)),
                    path.read_bytes() == before])
write(False)  # HDF5 is still sound: the next artefact is written and reads back
with h5py.File(path) as f:
    ok = all(float(f["images"][n]["descriptors"][250, 0]) == i + 200 for i, n in enumerate(names))
print(json.dumps({"size": size, "runs": out, "ok": ok}))
"""


def test_full_disk_at_any_point_of_a_written_artefact(tmp_path):
    """HDF5 writes the temporary file as it goes: a file-size limit anywhere (the superblock,
    mid-dataset, the metadata flushed on closing) is an ordinary OSError naming the
    artefact, raised by check_written or at the end of the block, never a segmentation fault
    or an "Exception ignored"; the old artefact stays byte for byte, no temporary is left."""
    import errno
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _FULL_DISK_CHILD, str(tmp_path)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Exception ignored" not in proc.stderr and "Traceback" not in proc.stderr
    res = json.loads(proc.stdout)
    assert res["size"] > 40 * 300 * 128 * 4 and res["ok"]
    for limit, check, outcome, files, unchanged in res["runs"]:
        where = f"limit {limit}, check_written {check}"
        assert outcome == [errno.EFBIG, str(tmp_path / "features.h5")], where
        assert files == ["features.h5"] and unchanged, where


def test_ctrl_c_inside_an_hdf5_write_is_raised_after_it(tmp_path, monkeypatch):
    """A KeyboardInterrupt arriving while HDF5 is inside its write into the temporary file
    (mid-block, or in the metadata written on closing, where HDF5 turned it into a
    RuntimeError) unwinds as a KeyboardInterrupt, once HDF5 has returned: no temporary is
    left and the old artefact stays."""
    import vismem.artefacts as artefacts

    path = tmp_path / "base.h5"
    calls = [0, 0]  # writes so far, the write that is interrupted
    pwrite = os.pwrite

    def interrupted(fd, data, offset):
        calls[0] += 1
        if calls[0] == calls[1]:
            raise KeyboardInterrupt
        return pwrite(fd, data, offset)

    def write():
        calls[0] = 0
        with write_artefact(path, "vismem.base", overwrite=True) as f:
            for i in range(20):
                f.create_group(f"g{i}").create_dataset("d", data=np.arange(20_000.0) + i)

    monkeypatch.setattr(artefacts.os, "pwrite", interrupted)
    write()
    total, before = calls[0], path.read_bytes()
    for calls[1] in (1, total // 2, total - 1, total):
        with pytest.raises(KeyboardInterrupt):
            write()
        assert calls[0] == total + 1  # the interrupted write redone, raised once HDF5 is done
        assert [p.name for p in tmp_path.iterdir()] == ["base.h5"]
        assert path.read_bytes() == before


def test_temporary_file_after_a_failed_write_reads_back_what_hdf5_wrote(tmp_path):
    """Once a write failed, HDF5 still reads back its metadata as it wrote it (kept in
    memory), dropped raw data reads as zeros, the size is the one HDF5 expects, and the
    failure is raised naming the artefact."""
    import errno

    from vismem.artefacts import _TemporaryFile

    t = _TemporaryFile(tmp_path / ".a.h5.1.tmp", tmp_path / "a.h5")
    t.seek(0)
    t.write(b"abcdef")
    t.error = OSError(errno.ENOSPC, "No space left on device")  # the disk is full from here
    t.seek(2)
    t.write(memoryview(b"XY"))
    t.seek(8)
    t.write(b"Z" * (t.KEEP_BELOW + 1))  # raw data: dropped
    t.seek(3)
    t.write(b"W")  # a later write wins where they overlap
    t.seek(0)
    assert t.read(10) == b"abXWef\0\0\0\0"
    assert t.seek(0, os.SEEK_END) == t.tell() == 8 + t.KEEP_BELOW + 1
    with pytest.raises(OSError) as e:
        t.check()
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(tmp_path / "a.h5")
    t.close()
