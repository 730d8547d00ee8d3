"""Run the benchmarks in turn (``make bench``); each writes its figures file in docs/, the
issue-13 ones also their section of benchmarks/results.json, whose targets are then
summarised in docs/BENCHMARKS.md.

``make bench`` (no flag) is the bounded run: the quick graph/index figures, the COLMAP
comparison, scaling at 100 and 400 images (the 100-image base also builds the expansion's
graph and the exhaustive one), the same on the distinct scene with the expansion at 400 too,
retrieval at 10⁵ and 10⁶ descriptors, the 20-task batch of the three methods, a Dask worker
lost mid-run. From a fresh clone on 21 Dec it took 33.5 min, the virtual environment
included (scaling 8 and 9 min, retrieval 11 min). Its scaling runs have their own sections
(``scaling_upto400``, ``scaling_distinct_upto400``) and pages, so that they never replace the
full grid's. ``make bench ARGS=--full`` adds the 1600-image scaling runs with their edge check
(on the distinct scene with the expansion too), retrieval at 10⁷, the full graph/index run and
the servo batch (about 2 hours more); ``--big`` also the 6400-image base (retrieval only,
40 min). The figures are machine- and load-dependent: run on a quiet
machine, and compare as ratios within one run.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def plan(full: bool, big: bool) -> list[list[str]]:
    runs = [
        ["bench_sim.py"],
        ["bench_servo.py"],
        ["bench_graph_index.py"] if full else ["bench_graph_index.py", "--quick"],
        ["bench_colmap.py", "--repeats", "5" if full else "3"],
        ["bench_scale.py", "--sizes", "100,400,1600" if full else "100,400"]
        + (["--big"] if big else []),
        # the same grid without repeated content, with the expansion beside the default
        [
            "bench_scale.py",
            "--scene",
            "distinct",
            "--sizes",
            "100,400,1600" if full else "100,400",
            "--variant-up-to",
            "1600" if full else "400",
        ],  # fmt: skip
        ["bench_retrieval.py", "--sizes", "1e5,1e6"],
        ["bench_batch_methods.py"],
        ["dask_lost_worker.py"],
    ]
    if full:
        # 10⁷ in its own run: its own section of results.json and its own table
        runs += [["bench_retrieval.py", "--sizes", "1e7"], ["batch_servo.py"],
                 ["bench_repeated.py"]]  # fmt: skip
    return runs


def main() -> int:
    args = sys.argv[1:]
    full, big = "--full" in args or "--big" in args, "--big" in args
    failed = []
    for script, *extra in plan(full, big):
        path = HERE / script
        if not path.exists():
            continue
        print(f"== {script} {' '.join(extra)}", flush=True)
        t = time.perf_counter()
        if subprocess.run([sys.executable, str(path), *extra]).returncode != 0:
            failed.append(script)
        print(f"== {script}: {time.perf_counter() - t:.0f} s", flush=True)
    sys.path.insert(0, str(HERE))
    import results

    results.update_summary()
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
