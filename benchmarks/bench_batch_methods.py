"""The 20-task servo batch with all three methods, through the executors (issue 13): wall
time against the 5-minute target on 2 cores, and every method's success on it.

Run: ``.venv/bin/python benchmarks/bench_batch_methods.py [--jobs 2] [--executor local|dask]
[--scheduler tcp://HOST:PORT] [--n 20]``. It is ``compare_methods.py`` reduced to the batch
(no paper task, no crossing batch, no variants, no sweep, the native speed profile): the base
of ``configs/paper.yaml`` built, the tasks drawn and planned as ``batch_servo.py`` does, then
``potential``, ``ibvs-sequential`` and ``ibvs-switching`` on the free camera on every task.
The whole of it is timed, base and planning included. Writes the ``servo_batch_methods``
section of benchmarks/results.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import compare_methods  # noqa: E402
import results  # noqa: E402

TARGET_S = 300.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=20, help="tasks of the batch")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--executor", choices=["local", "dask"], default="local")
    ap.add_argument("--scheduler", default=None)
    args = ap.parse_args()
    argv = [
        "--batch-n", str(args.n), "--crossing-n", "0", "--no-paper", "--profiles", "native",
        "--variants", "", "--sweep", "", "--out", "-", "--jobs", str(args.jobs),
        "--executor", args.executor,
    ] + (["--scheduler", args.scheduler] if args.scheduler else [])  # fmt: skip
    load0 = results.load()
    t0 = time.perf_counter()
    st = compare_methods.main(argv)
    wall = time.perf_counter() - t0
    per = {}
    for a in st.aggs.get("batch, native", []):
        per[a.label] = {"converged": a.converged, "tasks": a.n}
    runs = sum(v["tasks"] for v in per.values())
    ok = ", ".join(f"{k} {v['converged']}/{v['tasks']}" for k, v in per.items())
    print(f"\n{runs} runs in {wall:.0f} s ({wall / 60:.1f} min) on {args.jobs} "
          f"{args.executor} workers; {ok}")  # fmt: skip
    results.record(
        "servo_batch_methods",
        {"wall_s": wall, "runs": runs, "jobs": args.jobs, "executor": args.executor,
         "methods": per, "load_start": load0, "load_end": results.load(),
         "cpu_s": st.info.get("cpu_s")},
        [results.target(
            f"the {args.n}-task batch, all three methods, {args.jobs} {args.executor} workers",
            "≤ 5 min", f"{wall / 60:.1f} min ({runs} runs; {ok}; load {load0[0]:.1f})",
            wall <= TARGET_S,
            "wall time includes building the base and planning the tasks",
        )],
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
