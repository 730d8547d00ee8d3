"""A Dask worker killed in the middle of build-graph (issue 13): the run must finish with
the artefacts of ``--jobs 1``.

Starts a ``dask scheduler`` and two ``dask worker --nthreads 1 --no-nanny`` processes on this
machine, builds the graph of a 12-image simulated base with ``--executor dask --scheduler
…``, kills one worker with SIGKILL as soon as features.h5 is written (pair verification
under way), and compares features.h5 and graph.h5 with a ``--jobs 1`` build of the same base
dataset by dataset (all but the creation time, the input hashes, the command line and the
timing group). Not a test: it needs real processes and takes a minute or more.

Run: ``.venv/bin/python benchmarks/dask_lost_worker.py [--port 8799]``; exit 0 when identical.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))

import results  # noqa: E402
from workspace_fixtures import artefact_content, assert_same_content, small_config  # noqa: E402

BIN = Path(sys.executable).parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--port", type=int, default=8799)
    ap.add_argument("--no-record", action="store_true", help="do not write results.json")
    a = ap.parse_args()
    from vismem.stages import capture_base

    address = f"tcp://127.0.0.1:{a.port}"
    procs = []
    with tempfile.TemporaryDirectory(prefix="vismem-lost-") as d:
        tmp = Path(d)
        cfg = small_config()
        for name in ("ref", "lost"):
            capture_base.run_simulated(cfg, tmp / name)
        cfg_file = tmp / "small.yaml"
        cfg_file.write_text(cfg.to_yaml())
        log = open(tmp / "dask.log", "w")  # noqa: SIM115  (closed below)
        try:
            procs.append(subprocess.Popen([BIN / "dask", "scheduler", "--port", str(a.port),
                                           "--no-dashboard"], stdout=log, stderr=log))  # fmt: skip
            time.sleep(5)
            workers = [
                subprocess.Popen([BIN / "dask", "worker", address, "--nthreads", "1",
                                  "--no-nanny", "--no-dashboard"], stdout=log, stderr=log)
                for _ in range(2)
            ]  # fmt: skip
            procs += workers
            vismem = [sys.executable, "-m", "vismem", "build-graph", "-c", str(cfg_file), "-q"]
            subprocess.run(vismem + ["-w", str(tmp / "ref"), "--jobs", "1"], check=True)
            run = subprocess.Popen(
                vismem + ["-w", str(tmp / "lost"), "--executor", "dask", "--scheduler", address]
            )
            while not (tmp / "lost" / "features.h5").exists() and run.poll() is None:
                time.sleep(0.1)
            time.sleep(0.5)
            os.kill(workers[0].pid, signal.SIGKILL)
            print(f"killed worker {workers[0].pid} during pair verification", flush=True)
            if run.wait() != 0:
                print("the run with a lost worker failed", file=sys.stderr)
                return 1
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:  # a worker may wait for the scheduler it lost: not forever
                try:
                    p.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            log.close()
        differs = []
        for name in ("features.h5", "graph.h5"):
            ref, lost = (artefact_content(tmp / w / name) for w in ("ref", "lost"))
            ref.pop("@command"), lost.pop("@command")
            try:
                assert_same_content(ref, lost)
                print(f"{name}: identical to --jobs 1")
            except AssertionError as e:
                differs.append(name)
                print(f"{name}: differs from --jobs 1: {e}", file=sys.stderr)
    if not a.no_record:
        measured = "identical" if not differs else f"{', '.join(differs)} differ"
        results.record("dask_lost_worker", {"images": 12, "workers": 2}, [results.target(
            "a Dask worker killed (SIGKILL) during pair verification: the run finishes, "
            "features.h5 and graph.h5 as with --jobs 1", "identical", measured, not differs,
        )])  # fmt: skip
    return 1 if differs else 0


if __name__ == "__main__":
    raise SystemExit(main())
