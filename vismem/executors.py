"""Where the work of build-graph (and of the batch benchmarks) runs: executors.

An executor maps a task function over tasks and hands the results back, in the order of
the tasks, to the one process that writes the artefacts. Two kinds:

- ``local``: this machine. ``workers`` = 1 runs the tasks in this process; more spawns a
  process pool (spawn, not fork: FAISS's OpenMP runtime does not survive a fork).
- ``dask``: the workers of a ``dask.distributed`` cluster, given by its scheduler's address
  (``tcp://HOST:PORT``), or, without an address, a cluster of ``workers`` processes started
  on this machine for the run. Tasks are submitted a window at a time (so that neither the
  scheduler nor this process holds every task and result at once), results stream back as
  they complete; a worker lost mid-task has its tasks (and the data they need) rerun
  elsewhere by the scheduler.

Local workers see this machine's files, so their tasks name the workspace's files and read
them; a cluster's workers may not, so tasks sent there carry their data (:attr:`shares_files`).
Every task result depends only on its arguments, so the artefacts are the same whatever the
executor and the number of workers.
"""

from __future__ import annotations

import collections
import multiprocessing
import uuid
from collections.abc import Callable, Iterable, Iterator
from typing import Literal

from vismem.errors import BadInput
from vismem.log import logger

ExecutorKind = Literal["local", "dask"]

_INIT_DONE: set = set()


def one_thread() -> tuple[int, int]:
    """One thread for OpenCV and FAISS: parallelism comes from processes, and results then
    cannot depend on the thread count. Returns the counts before."""
    import cv2
    import faiss

    before = (cv2.getNumThreads(), faiss.omp_get_max_threads())
    cv2.setNumThreads(1)
    faiss.omp_set_num_threads(1)
    return before


def restore_threads(before: tuple[int, int]) -> None:
    import cv2
    import faiss

    cv2.setNumThreads(before[0])
    faiss.omp_set_num_threads(before[1])


def _worker_init(initializer, initargs) -> None:
    import signal

    # Ctrl-C reaches the whole process group: only the parent handles it (it terminates
    # the pool and keeps what was done); workers would only print tracebacks
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    one_thread()
    if initializer is not None:
        initializer(*initargs)


class Executor:
    """Runs ``fn(task)`` for every task; results come back here, in the order of the tasks."""

    kind: str = ""
    #: the workers read this machine's files (tasks may name files instead of carrying data)
    shares_files: bool = True
    workers: int = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(wait=exc[0] is None)
        return False

    def start(self) -> None:
        """Start the workers now (they start up while this process reads its inputs)."""

    def map(self, fn: Callable, tasks: Iterable, *, single_thread: bool = False) -> Iterator:
        raise NotImplementedError

    def close(self, wait: bool = True) -> None:
        """Stop the workers this executor started; ``wait=False``: now, dropping the tasks
        still queued (after an error, or when the caller has all the results it wants)."""


class LocalExecutor(Executor):
    """This process (``workers`` = 1) or a pool of spawned processes, created on first use
    and shared by every phase. ``initializer(*initargs)`` runs once in every worker (and in
    this process when it runs the tasks itself)."""

    kind = "local"

    def __init__(self, workers: int = 1, initializer=None, initargs=(), chunksize: int = 1):
        self.workers = max(1, int(workers))
        self.initializer, self.initargs = initializer, tuple(initargs)
        self.chunksize = chunksize
        self.pool = None
        self._init_here = False

    def start(self) -> None:
        if self.workers > 1 and self.pool is None:
            ctx = multiprocessing.get_context("spawn")
            self.pool = ctx.Pool(
                self.workers, initializer=_worker_init, initargs=(self.initializer, self.initargs)
            )

    def map(self, fn, tasks, *, single_thread: bool = False, chunksize: int | None = None):
        """``single_thread``: run this process's OpenCV/FAISS on one thread meanwhile when it
        runs the tasks itself (workers always are), so no result depends on the thread count."""
        tasks = tasks if isinstance(tasks, list) else list(tasks)
        if self.workers <= 1 or len(tasks) <= 1:
            if self.initializer is not None and not self._init_here:
                self.initializer(*self.initargs)
                self._init_here = True
            before = one_thread() if single_thread else None
            try:
                yield from map(fn, tasks)
            finally:
                if before is not None:
                    restore_threads(before)
            return
        self.start()
        yield from self.pool.imap(fn, tasks, chunksize=chunksize or self.chunksize)

    def close(self, wait: bool = True) -> None:
        if self.pool is not None:
            if wait:
                self.pool.close()
            else:
                self.pool.terminate()
            self.pool.join()
            self.pool = None


def _dask_call(fn, task, token, initializer, initargs):
    """A task on a Dask worker: one OpenCV/FAISS thread and the initializer, once per worker
    process and executor (``token``), then the task."""
    if token not in _INIT_DONE:
        one_thread()
        if initializer is not None:
            initializer(*initargs)
        _INIT_DONE.add(token)
    return fn(task)


def _identity(x):
    return x


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise BadInput(
            "--executor dask needs the dask.distributed package, which is not installed. "
            "Install it with `pip install 'vismem[dask]'` (or `pip install 'dask[distributed]'`)"
            ", or use --executor local."
        ) from None
    return distributed


class DaskExecutor(Executor):
    """The workers of a ``dask.distributed`` cluster (``scheduler`` = its address), or of a
    cluster of ``workers`` single-threaded processes started here for the run (``scheduler``
    None). ``window`` tasks in flight per worker thread."""

    kind = "dask"
    shares_files = False

    def __init__(
        self,
        scheduler: str | None = None,
        workers: int = 1,
        initializer=None,
        initargs=(),
        window: int = 4,
        client=None,
    ):
        self.scheduler = scheduler
        self.workers = max(1, int(workers))
        self.initializer, self.initargs = initializer, tuple(initargs)
        self.window = window
        self.client = client
        self._own_client = client is None
        self._cluster = None
        self._token = uuid.uuid4().hex

    def start(self) -> None:
        if self.client is not None:
            return
        distributed = _import_distributed()
        if self.scheduler:
            try:
                self.client = distributed.Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError) as e:
                raise BadInput(
                    f"--scheduler {self.scheduler}: no Dask scheduler answers there ({e}). "
                    "Start one with `dask scheduler` and workers with `dask worker "
                    f"{self.scheduler} --nthreads 1`, or drop --scheduler to start a cluster "
                    "on this machine."
                ) from None
        else:
            self._cluster = distributed.LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            self.client = distributed.Client(self._cluster)
        logger.info("dask: %s, %d worker threads", self.client.scheduler.address, self.nthreads)

    @property
    def nthreads(self) -> int:
        return max(1, sum(self.client.nthreads().values())) if self.client else self.workers

    def map(self, fn, tasks, *, single_thread: bool = False, chunksize: int | None = None):
        """Submit ``window`` tasks per worker thread at a time; yield results in task order.
        ``single_thread`` is always true on Dask workers."""
        del single_thread, chunksize
        self.start()
        window = max(2, self.window * self.nthreads)
        pending: collections.deque = collections.deque()
        it = iter(tasks)
        try:
            for task in it:
                pending.append(
                    self.client.submit(
                        _dask_call,
                        fn,
                        task,
                        self._token,
                        self.initializer,
                        self.initargs,
                        pure=False,
                    )
                )
                if len(pending) >= window:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for fut in pending:
                fut.cancel()

    def scatter(self, data: list) -> list:
        """Put ``data`` on the cluster's workers once; the returned futures stand for it in
        tasks. Each item is the result of a task that holds it (not scattered data): a
        worker lost with it has it recomputed elsewhere from the scheduler's copy of the
        task, instead of failing the tasks that need it."""
        self.start()
        return [self.client.submit(_identity, x, pure=False) for x in data]

    def close(self, wait: bool = True) -> None:
        del wait  # map() cancels the tasks it submitted and did not hand back
        if self._own_client and self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_executor(
    kind: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    initializer=None,
    initargs=(),
) -> Executor:
    """The executor of ``kind`` ("local" or "dask"); ``scheduler`` only with dask."""
    if kind == "local":
        if scheduler:
            raise BadInput(
                f"--scheduler {scheduler} goes with --executor dask (the local executor runs "
                "on this machine)."
            )
        return LocalExecutor(workers, initializer, initargs)
    if kind == "dask":
        _import_distributed()
        return DaskExecutor(scheduler, workers, initializer, initargs)
    raise BadInput(f"--executor {kind}: expected local or dask.")
