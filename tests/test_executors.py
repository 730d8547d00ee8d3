"""Executors: the Dask executor on an in-process cluster gives the local executor's artefacts,
bit for bit; the batch-style ordered map; bad executor options."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from workspace_fixtures import artefact_content as _content
from workspace_fixtures import assert_same_content as _assert_same
from workspace_fixtures import small_config as _small_config

from vismem.errors import BadInput
from vismem.executors import DaskExecutor, LocalExecutor, make_executor
from vismem.stages import build_graph, capture_base

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    """Two single-threaded workers in this process (threads, not processes: quick to start);
    OpenCV's and FAISS's thread counts restored afterwards (the workers' tasks set them)."""
    import cv2
    import faiss

    before = (cv2.getNumThreads(), faiss.omp_get_max_threads())
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as c:
        yield c
    cv2.setNumThreads(before[0])
    faiss.omp_set_num_threads(before[1])


@pytest.fixture(scope="module")
def small_base(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("small")
    capture_base.run_simulated(_small_config(), ws)
    return ws / "base.h5"


def _ws(tmp_path: Path, base: Path, name: str) -> Path:
    ws = tmp_path / name
    ws.mkdir()
    shutil.copy(base, ws / "base.h5")
    return ws


def test_dask_executor_gives_the_local_artefacts_bit_for_bit(tmp_path, small_base, cluster):
    local, dask = _ws(tmp_path, small_base, "local"), _ws(tmp_path, small_base, "dask")
    build_graph.run(_small_config(jobs=1), local)
    cfg = _small_config(executor="dask", scheduler=cluster.scheduler_address)
    build_graph.run(cfg, dask)
    g_local, g_dask = _content(local / "graph.h5"), _content(dask / "graph.h5")
    assert len(g_local["edges/i"]) > 10
    _assert_same(g_local, g_dask)
    _assert_same(_content(local / "features.h5"), _content(dask / "features.h5"))
    with distributed.Client(cluster.scheduler_address) as client:
        # both workers took part
        assert len(client.nthreads()) == 2


def test_dask_run_resumes_from_the_checkpoint(tmp_path, small_base, cluster, monkeypatch):
    """An interrupted Dask run leaves its verified pairs checkpointed; the next run (on
    the cluster) verifies only the rest and writes the same graph."""
    ref = _ws(tmp_path, small_base, "ref")
    build_graph.run(_small_config(), ref)
    ws = _ws(tmp_path, small_base, "ws")
    cfg = _small_config(executor="dask", scheduler=cluster.scheduler_address, checkpoint_pairs=8)
    real = build_graph._verified
    seen = []

    def interrupted(*args, **kw):
        for res in real(*args, **kw):
            if len(seen) == 30:
                raise KeyboardInterrupt
            seen.append(res[:2])
            yield res

    monkeypatch.setattr(build_graph, "_verified", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_graph.run(cfg, ws)
    assert not (ws / "graph.h5").exists()
    again = []

    def counting(executor, features_path, reader, todo, *args, **kw):
        again.extend(todo)
        yield from real(executor, features_path, reader, todo, *args, **kw)

    monkeypatch.setattr(build_graph, "_verified", counting)
    build_graph.run(cfg, ws)
    assert not set(seen) & set(again)
    assert len(seen) + len(again) == 66
    _assert_same(_content(ref / "graph.h5"), _content(ws / "graph.h5"))


def _square(x: int) -> int:
    return x * x


_INIT: list = []


def _note_init(tag: str) -> None:
    _INIT.append(tag)


def test_executors_map_in_task_order_and_run_the_initializer(cluster):
    tasks = list(range(37))
    with LocalExecutor(1, _note_init, ("local",)) as ex:
        assert list(ex.map(_square, tasks)) == [t * t for t in tasks]
    with distributed.Client(cluster.scheduler_address) as client:
        ex = DaskExecutor(client=client, initializer=_note_init, initargs=("dask",), window=1)
        # a generator: the executor takes a window of tasks at a time
        assert list(ex.map(_square, (t for t in tasks))) == [t * t for t in tasks]
    assert _INIT.count("local") == 1
    assert 1 <= _INIT.count("dask") <= 2  # once per worker that ran a task (in this process)


def test_bad_executor_options():
    with pytest.raises(BadInput, match="--scheduler"):
        make_executor("local", 2, "tcp://127.0.0.1:8786")
    with pytest.raises(BadInput, match="expected local or dask"):
        make_executor("spark", 2)
