"""Experiment A as a study (issue 11): every method on the paper task and on two batches of
random tasks, paired ratios with bootstrap confidence intervals, threshold sweeps, and the
variants that test the potential's mechanism.

Run: ``make compare`` (``.venv/bin/python benchmarks/compare_methods.py``); options:
``--batch-n 20 --crossing-n 20 --no-paper --robot free|ur5 --jobs N --variants a,b
--sweep 8,10,15,20,30,40 --profiles native,equal --workspace WS``.

The image base of ``configs/paper.yaml`` is built once (capture-base, build-graph, index);
the tasks are the paper's and those of ``batch_servo.py`` (its task generator and seeds:
the 20-task batch from seed 0, the crossing batch from seed 500); each task's path is planned
once and every method, variant and threshold is run on that same path, scene and start.
Tasks are spread over processes (:func:`dispatch`, the one place that decides how).

Per run (a CSV row): converged or the reason, the principal point's path in ψ0 (from the
controller's homographies, and from ground truth), the 3D path, the rotation, the max tilt,
the fewest visible points of the selected set, the blind steps, the distance from the goal
when the final law took over, the time to converge, and the mean distance of the trajectory
to the polyline through the path views' principal points in ψ0. Per batch and speed profile:
success rates, and the ratio of each length to the potential's on the same task (median
over the tasks where both converged, with a 95 % percentile-bootstrap interval).

Ground truth is used to score only; no controller reads it. Nothing here tunes a method:
the baselines run at their defaults, and the sweeps give the switching baseline's rule the
same threshold N as the potential's N_M.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vismem.report.figures.study import study_figures
from vismem.study.analysis import BATCH_TITLES, DEFAULT_N, Design, study_profile_of
from vismem.study.rows import write_csv

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from batch_servo import DrawRules, build_base, machine, plan_task, task_world  # noqa: E402
from compare_analysis import Study, analyse, markdown, write_section  # noqa: E402
from trajectory_measures import (  # noqa: E402
    distance_to_polyline,
    length,
    pp_true_in_psi0,
    reference_polylines,
    resample,
)

CONFIG = ROOT / "configs" / "paper.yaml"
DOC = ROOT / "docs" / "EXPERIMENT-A.md"
CSV = ROOT / "docs" / "EXPERIMENT-A.csv"
FIGURES = ROOT / "docs" / "figures"

METHODS = ("potential", "ibvs-sequential", "ibvs-switching")
SWEEP_N = (8, 10, 15, 20, 30, 40)
#: the batches: name → (title, DrawRules, first seed); seeds as batch_servo.py's
BATCHES = {
    "batch": (BATCH_TITLES["batch"], DrawRules(), 0),
    "crossing": (BATCH_TITLES["crossing"], DrawRules(max_straight_texture_frac=0.02), 500),
}


# --- what is run ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Spec:
    """One controller setting: a method, config overrides and an optional law variant."""

    label: str
    method: str
    #: ((section, key, value), ...)
    overrides: tuple = ()
    #: the sweep's threshold N, or None
    threshold: int | None = None
    doc: str = ""


#: variants that can be named on the command line (besides ``METHOD+section.key=value``)
VARIANTS = {
    "potential-core50": Spec(
        "potential-core50", "potential", (("servo", "potential.core_fraction", 0.5),),
        doc="attracts only each set's core: the points nearest its centroid whose bounding box "
        "covers ≤ 50 % of C_free (`servo.potential.core_fraction: 0.5`)",
    ),
    "potential-core25": Spec(
        "potential-core25", "potential", (("servo", "potential.core_fraction", 0.25),),
        doc="attracts only each set's core: the points nearest its centroid whose bounding box "
        "covers ≤ 25 % of C_free (`servo.potential.core_fraction: 0.25`)",
    ),
    "potential-lookahead50": Spec(
        "potential-lookahead50", "potential", (("servo", "potential.lookahead", 0.5),),
        doc="look-ahead: half of M_{i*+1}'s outside points (evenly spread) attracted with "
        "M_{i*}'s (`servo.potential.lookahead: 0.5`)",
    ),
    "potential-lookahead100": Spec(
        "potential-lookahead100", "potential", (("servo", "potential.lookahead", 1.0),),
        doc="look-ahead: all of M_{i*+1}'s outside points attracted with M_{i*}'s "
        "(`servo.potential.lookahead: 1`)",
    ),
}  # fmt: skip
DEFAULT_VARIANTS = tuple(VARIANTS)


def parse_variant(text: str) -> Spec:
    """A registered variant name, or ``METHOD+section.key=value+...`` (values in YAML)."""
    import yaml

    if text in VARIANTS:
        return VARIANTS[text]
    method, *kvs = text.split("+")
    if method not in METHODS or not kvs:
        raise ValueError(
            f"variant {text!r}: expected one of {', '.join(VARIANTS)} or "
            f"METHOD+section.key=value with METHOD in {', '.join(METHODS)}"
        )
    over = []
    for kv in kvs:
        key, _, value = kv.partition("=")
        section, _, name = key.partition(".")
        if not name or not value:
            raise ValueError(f"variant {text!r}: {kv!r} is not section.key=value")
        v = yaml.safe_load(value)
        over.append((section, name, tuple(v) if isinstance(v, list) else v))
    return Spec(text, method, tuple(over), doc=", ".join(kvs))


def sweep_specs(thresholds) -> list[Spec]:
    """The same threshold N for the potential's N_M and the switching baseline's rule."""
    out = []
    for N in thresholds:
        out.append(Spec(f"potential N={N}", "potential", (("servo", "n_m", N),), threshold=N))
        out.append(
            Spec(f"ibvs-switching N={N}", "ibvs-switching",
                 (("ibvs_switching", "switch_min_points", N),), threshold=N)
        )  # fmt: skip
    return out


def speed_profiles() -> tuple[str, ...]:
    """The loop's speed profiles this code has (``loop.speed_profile``), native first."""
    from vismem.servo.loop import LoopConfig

    f = {x.name: x for x in dataclasses.fields(LoopConfig)}
    if "speed_profile" not in f:
        return ("native",)
    return ("native", "equal")


@dataclass(frozen=True)
class RunPlan:
    """Which (spec, profile) pairs each task runs."""

    methods: tuple[Spec, ...]
    variants: tuple[Spec, ...]
    sweep: tuple[Spec, ...]
    profiles: tuple[str, ...]
    #: the profile of the variants and the sweep
    study_profile: str
    #: the batches the sweep runs on
    sweep_batches: tuple[str, ...] = ("batch", "crossing")

    def phases(self, batch: str = "batch") -> list[list[tuple[Spec, str]]]:
        """The (spec, profile) pairs to run on a task of ``batch``, in phases, each run on
        every task in turn, so that a run stopped early already has the most important
        rows everywhere: the methods; the variants on the first batch, then on the others;
        the sweep (both methods at each threshold, task after task, on ``sweep_batches``)."""
        first = next(iter(BATCHES))
        variants = [(s, self.study_profile) for s in self.variants]
        # a threshold equal to the defaults is the default run: not run twice
        sweep = [s for s in self.sweep if s.threshold != DEFAULT_N and batch in self.sweep_batches]
        return [
            [(s, p) for p in self.profiles for s in self.methods],
            variants if batch in (first, "paper") else [],
            variants if batch not in (first, "paper") else [],
            [(s, self.study_profile) for s in sweep],
        ]

    def runs(self) -> list[tuple[Spec, str]]:
        return [x for ph in self.phases() for x in ph]

    def design(self) -> Design:
        """The plan by label, as the analysis takes it."""
        return Design(
            methods=tuple(s.label for s in self.methods),
            variants=tuple(s.label for s in self.variants),
            thresholds=tuple(sorted({s.threshold for s in self.sweep})),
            profiles=self.profiles,
            study_profile=self.study_profile,
            sweep_batches=self.sweep_batches,
        )


def configured(cfg, spec: Spec, profile: str, robot: str, seed: int):
    """``cfg`` with the spec's overrides, the robot, the speed profile and the loop's seed."""
    cfg = cfg.replace("robot", dataclasses.replace(cfg.robot, kind=robot))
    loop = dataclasses.replace(cfg.loop, seed=seed)
    if profile != "native":
        loop = dataclasses.replace(loop, speed_profile=profile)
    cfg = cfg.replace("loop", loop)
    for section, key, value in spec.overrides:
        cfg = cfg.replace(section, with_key(getattr(cfg, section), key, value, section))
    return cfg


def with_key(obj, key: str, value, where: str):
    """``obj`` (a config dataclass) with ``key`` (dotted for subsections) set to ``value``.

    A key that moved to a subsection (a section's ``MOVED_KEYS``, e.g. ``servo.n_m`` →
    ``servo.perception.n_m``) is followed, so that the names given here work on either layout.
    """
    head, _, rest = key.partition(".")
    names = {f.name for f in dataclasses.fields(obj)}
    if head not in names:
        moved = getattr(obj, "MOVED_KEYS", {}).get(key)
        if moved is None:
            raise KeyError(f"{where}.{key}: no such key")
        return with_key(obj, moved.split(".", 1)[1], value, where)
    if rest:
        value = with_key(getattr(obj, head), rest, value, f"{where}.{head}")
    return dataclasses.replace(obj, **{head: value})


def controller_for(spec: Spec, cfg, path, K):
    from vismem.stages.servo_sim import make_controller

    return make_controller(spec.method, cfg, path, K)


# --- dispatch --------------------------------------------------------------------------------


def dispatch(fn, items: list, ex, on_result=None) -> list:
    """``[fn(x) for x in items]`` on the executor ``ex`` (:mod:`vismem.executors`: this
    process, a local pool or a Dask cluster), in order; ``on_result(k, result)`` is called as
    results arrive. The only place that decides how the work is spread."""
    out = []
    for k, r in enumerate(ex.map(fn, items)):
        out.append(r)
        if on_result:
            on_result(k, r)
    return out


def open_executor(kind: str, jobs: int, scheduler: str | None):
    """The executor of ``--executor``; a Dask cluster's workers get this benchmark's modules
    (they pickle the tasks' functions by reference to them)."""
    from vismem.executors import make_executor

    ex = make_executor(kind, jobs, scheduler)
    if kind == "dask":
        ex.start()
        here = Path(__file__).resolve().parent
        for name in ("batch_servo", "trajectory_measures", "compare_analysis", "compare_methods"):
            ex.client.upload_file(str(here / f"{name}.py"))
    return ex


# --- one task ------------------------------------------------------------------------------


_WORLD: dict = {}


def _world(ws: Path):
    """Per-process: the config, and what drawing a task needs (built once)."""
    if _WORLD.get("ws") != ws:
        import cv2

        from vismem.config import load_config

        cv2.setNumThreads(1)
        cfg = load_config(CONFIG)
        photos, reachable = task_world(cfg)
        _WORLD.update(ws=ws, cfg=cfg, photos=photos, reachable=reachable)
    return _WORLD


def select_task(item: tuple) -> dict:
    """Plan the task ``item`` = (ws, batch, seed, replan): the paper's (seed None) or a drawn
    one; without ``replan`` a path already planned after the index was built is kept."""
    ws, batch, seed, replan = item
    c0 = time.process_time()
    W = _world(ws)
    if batch == "paper":
        from vismem.stages import plan_path

        p = ws / "paths" / f"{W['cfg'].task.name}.h5"
        if replan or not p.exists() or p.stat().st_mtime < (ws / "index.h5").stat().st_mtime:
            plan_path.run(W["cfg"], ws, overwrite=True)
        out = {"seed": -1, "status": "accepted", "task_name": W["cfg"].task.name}
    else:
        out, _ = plan_task(
            W["cfg"], ws, seed, BATCHES[batch][1], W["photos"], W["reachable"], replan
        )
        if out["status"] == "accepted":
            out["task_name"] = out["task"].name
    out.update(batch=batch, cpu_s=time.process_time() - c0, pid=os.getpid())
    return out


def handover(rows: dict, gt_goal: np.ndarray) -> tuple[float, float, int]:
    """(mm, deg, step) from the goal when the final law took over; NaN, NaN, -1 if never."""
    from vismem.servo.loop import pose_error

    phase = np.asarray(rows["phase"])
    if not np.any(phase == 1):
        return math.nan, math.nan, -1
    k = int(np.argmax(phase == 1))
    mm, deg = pose_error(np.asarray(rows["w_T_c"][k]), gt_goal)
    return mm, deg, k


def measure(res, K: np.ndarray, gt: list, views: np.ndarray, dt: float) -> dict:
    """The row of one run (see the module docstring)."""
    s = res.summary
    w_T_c = np.asarray(res.rows["w_T_c"])
    pp = pp_true_in_psi0(K, w_T_c, gt[0])
    mm, deg, k = handover(res.rows, gt[-1])
    converged = bool(s["converged"])
    return {
        "converged": converged,
        "reason": s["reason"],
        "steps": int(s["steps"]),
        "time_s": s["steps"] * dt if converged else math.nan,
        "pp_path_px": float(s["pp_path_length_px"]),
        "pp_true_px": length(pp),
        "path_3d_m": float(s["path_length_m"]),
        "rotation_deg": float(s["rotation_deg"]),
        "max_tilt_deg": float(s["max_tilt_deg"]),
        "min_visible": int(s["min_visible"]),
        "blind_steps": int(s["blind_steps"]),
        "handover_mm": mm,
        "handover_deg": deg,
        "handover_step": k,
        "to_views_px": float(np.mean(distance_to_polyline(resample(pp), views))),
        "final_error_mm": float(s["final_error_mm"]),
        "final_error_deg": float(s["final_error_deg"]),
    }


#: what the runs do not depend on: the CLI, the report and the study's analysis
NOT_IN_KEY = ("vismem/cli/", "vismem/report/", "vismem/stages/report.py", "vismem/study/")


def code_key() -> str:
    """What a cached row depends on: the files of vismem/ (but the CLI and the report) and the
    config, as git has them, uncommitted changes included."""
    import hashlib
    import subprocess

    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout

    files = [
        f for f in git("ls-files", "vismem", "configs/paper.yaml")
        .splitlines() if not f.startswith(NOT_IN_KEY)
    ]  # fmt: skip
    h = hashlib.sha1(git("ls-files", "-s", *files).encode())
    h.update(git("diff", "HEAD", "--", *files).encode())
    return h.hexdigest()[:12]


def _cache_file(item: dict, spec: Spec, profile: str) -> Path | None:
    if item.get("cache") is None:
        return None
    safe = "".join(c if c.isalnum() or c in "-=." else "_" for c in spec.label)
    d = Path(item["cache"])
    d.mkdir(parents=True, exist_ok=True)
    return d / f"{item['batch']}-{item['task_name']}-{safe}-{profile}-{item['robot']}.json"


def run_task(item: dict) -> dict:
    """Every (spec, profile) of ``item["runs"]`` on one task's path; its rows."""
    from vismem.base import read_scene_yaml
    from vismem.config import config_from_yaml
    from vismem.path_io import read_path
    from vismem.servo.loop import run_closed_loop
    from vismem.sim.render import Renderer
    from vismem.sim.robot import make_robot
    from vismem.sim.scene import Scene
    from vismem.workspace import Workspace

    c0, t0 = time.process_time(), time.perf_counter()
    rows, todo = [], []
    for spec, profile in item["runs"]:
        cached = _cache_file(item, spec, profile)
        if cached is not None and cached.exists():
            rows.append(json.loads(cached.read_text()))
        elif not item.get("cached_only"):
            todo.append((spec, profile, cached))
    out = {"rows": rows, "pid": os.getpid()}
    if not todo:
        return {**out, "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}
    ws = Workspace(item["ws"])
    W = _world(item["ws"])
    path, gt, _ = read_path(ws.path(item["task_name"]))
    gt = list(gt)
    world = config_from_yaml(read_scene_yaml(ws.base))
    renderer = Renderer(Scene.from_config(world.scene), world.camera)
    K = world.camera.K
    views, _ = reference_polylines(path, gt, K)
    for spec, profile, cached in todo:
        cfg = configured(W["cfg"], spec, profile, item["robot"], max(item["seed"], 0))
        robot = make_robot(cfg.robot)
        t = time.perf_counter()
        try:
            if not robot.reset(gt[0]).ok:
                raise RuntimeError(f"{item['task_name']}: initial pose unreachable")
            res = run_closed_loop(
                path, cfg.servo, robot, renderer, cfg.loop, w_T_c_desired=gt[-1],
                rng=np.random.default_rng(cfg.loop.seed),
                controller=controller_for(spec, cfg, path, K),
            )  # fmt: skip
        finally:
            close = getattr(robot, "close", None)
            if close:
                close()
        row = {
            "batch": item["batch"],
            "task": item["task_name"],
            "seed": item["seed"],
            "n_images": path.N + 1,
            "label": spec.label,
            "method": spec.method,
            "threshold": spec.threshold if spec.threshold is not None else "",
            "profile": profile,
            "robot": item["robot"],
            **measure(res, K, gt, views, cfg.loop.dt_s),
            "wall_s": time.perf_counter() - t,
        }
        rows.append(row)
        if cached is not None:
            tmp = cached.with_suffix(".tmp")
            tmp.write_text(json.dumps(row))
            tmp.replace(cached)
    return {**out, "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}


# --- main ----------------------------------------------------------------------------------


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _elsewhere_cpu_s(results: list[dict]) -> float:
    """CPU time the results report from processes other than this one (whose own time
    ``time.process_time`` counts)."""
    return sum(r["cpu_s"] for r in results if r["pid"] != os.getpid())


def select_tasks(
    ws: Path, counts: dict[str, int], paper: bool, ex, replan: bool = True
) -> tuple[list[dict], float]:
    """The paper task and the first ``counts[batch]`` accepted seeds of each batch, planned;
    and the CPU time spent in other processes."""
    items = [(ws, "paper", None, replan)] if paper else []
    for b, n in counts.items():
        items += [(ws, b, BATCHES[b][2] + k, replan) for k in range(n)]
    accepted: list[dict] = []
    tried = {b: n for b, n in counts.items()}
    cpu = 0.0
    while items:
        done = dispatch(select_task, items, ex)
        cpu += _elsewhere_cpu_s(done)
        items = []
        for d in done:
            if d["status"] == "accepted":
                accepted.append(d)
            else:
                _log(f"{d['batch']} seed {d['seed']} redrawn: {d['why']}")
        for b, n in counts.items():
            have = sum(d["batch"] == b for d in accepted)
            more = n - have
            if more > 0 and tried[b] < 500:
                items += [(ws, b, BATCHES[b][2] + tried[b] + k, replan) for k in range(more)]
                tried[b] += more
    order = {"paper": -1, **{b: k for k, b in enumerate(BATCHES)}}
    accepted.sort(key=lambda d: (order[d["batch"]], d["seed"]))
    return accepted, cpu


def planned_tasks(ws: Path, counts: dict[str, int], paper: bool) -> list[dict]:
    """The tasks already planned in ``ws`` (``paths/``): the paper task and the first
    ``counts[batch]`` seeds of each batch's range that have a path (for ``--cached-only``)."""
    have = {p.stem for p in (ws / "paths").glob("*.h5")}
    out = []
    if paper and "paper" in have:
        out.append({"batch": "paper", "seed": -1, "task_name": "paper"})
    for b, n in counts.items():
        first = BATCHES[b][2]
        seeds = [k for k in range(first, first + 500) if f"batch{k}" in have][:n]
        out += [{"batch": b, "seed": k, "task_name": f"batch{k}"} for k in seeds]
    return out


def main(argv: list[str] | None = None) -> Study:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--batch-n", type=int, default=20, help="tasks of the batch (0: none)")
    ap.add_argument("--crossing-n", type=int, default=20, help="tasks of the crossing batch")
    ap.add_argument("--no-paper", action="store_true", help="leave out the paper task")
    ap.add_argument("--robot", choices=["free", "ur5"], default="free")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes")
    ap.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="where the tasks run (vismem.executors); the rows are the same",
    )
    ap.add_argument("--scheduler", default=None,
                    help="with --executor dask: tcp://HOST:PORT of a running scheduler "
                    "(default: a LocalCluster of --jobs workers)")  # fmt: skip
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS),
                    help="comma-separated: " + ", ".join(VARIANTS)
                    + ", or METHOD+section.key=value[+...]")  # fmt: skip
    ap.add_argument("--sweep", default=",".join(map(str, SWEEP_N)),
                    help="thresholds N of the sweep ('' for none)")  # fmt: skip
    ap.add_argument("--sweep-batches", default=",".join(BATCHES),
                    help="batches the sweep runs on")  # fmt: skip
    ap.add_argument("--profiles", default=None,
                    help="speed profiles (default: every one the loop has)")  # fmt: skip
    ap.add_argument("--workspace", type=Path, help="reuse/keep this workspace (default: temp); "
                    "paths planned there after its index are kept")  # fmt: skip
    ap.add_argument("--cache", type=Path, help="keep each run's row in this folder and reuse "
                    "rows of the same code (vismem/, the config)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=DOC, help="markdown file ('-': print only)")
    ap.add_argument("--csv", type=Path, default=CSV)
    ap.add_argument("--figures", type=Path, default=FIGURES)
    ap.add_argument("--cached-only", action="store_true",
                    help="with --cache: tables from the cached rows alone (runs not cached "
                    "are left out, and the tables count what is there)")  # fmt: skip
    ap.add_argument("--raw", type=Path, help="also pickle the rows, plan and info to this file")
    ap.add_argument("--report-from", type=Path,
                    help="only rewrite the tables, CSV and figures from a --raw file")  # fmt: skip
    args = ap.parse_args(argv)
    if args.report_from:
        import pickle

        rows, plan, info = pickle.loads(args.report_from.read_bytes())
        return _emit(analyse(rows, plan, info), args)
    try:
        variants = tuple(parse_variant(v) for v in args.variants.split(",") if v)
    except ValueError as e:
        ap.error(str(e))
    have = speed_profiles()
    profiles = tuple(p for p in (args.profiles or ",".join(have)).split(",") if p)
    if bad := [p for p in profiles if p not in have]:
        ap.error(f"speed profiles {bad}: this code has {', '.join(have)}")
    thresholds = tuple(int(x) for x in args.sweep.split(",") if x)
    plan = RunPlan(
        methods=tuple(Spec(m, m) for m in METHODS),
        variants=variants,
        sweep=tuple(sweep_specs(thresholds)),
        profiles=profiles,
        study_profile=study_profile_of(profiles),
        sweep_batches=tuple(b for b in args.sweep_batches.split(",") if b),
    )
    info = machine()
    info.update(
        date=datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
        command="make compare" if argv is None and len(sys.argv) == 1
        else "benchmarks/compare_methods.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        jobs=args.jobs, executor=args.executor, robot=args.robot,
        profiles_available=len(have),
    )  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    counts = {b: n for b, n in (("batch", args.batch_n), ("crossing", args.crossing_n)) if n > 0}
    with (
        tempfile.TemporaryDirectory(prefix="vismem-compare-") as tmp,
        open_executor(args.executor, args.jobs, args.scheduler) as ex,
    ):
        ws = (args.workspace or Path(tmp) / "ws").resolve()
        if not (ws / "index.h5").exists():
            _log(f"building the base in {ws} …")
            build_base(ws)
        if args.cached_only:
            tasks, select_cpu = planned_tasks(ws, counts, not args.no_paper), 0.0
        else:
            tasks, select_cpu = select_tasks(
                ws, counts, not args.no_paper, ex, replan=args.workspace is None
            )
        _log(f"{len(tasks)} tasks planned in {time.perf_counter() - t0:.0f} s; "
             f"{len(plan.runs())} runs each")  # fmt: skip
        cache = args.cache / code_key() if args.cache else None
        items = [
            {"ws": ws, "batch": d["batch"], "task_name": d["task_name"], "seed": d["seed"],
             "robot": args.robot, "runs": phase, "cache": cache,
             "cached_only": args.cached_only}
            for k in range(len(plan.phases()))
            for d in tasks
            if (phase := plan.phases(d["batch"])[k])
        ]  # fmt: skip

        def progress(k, r):
            bad = [x["label"] for x in r["rows"] if not x["converged"]]
            what = f"; not converged: {', '.join(bad)}" if bad else ""
            _log(f"[{k + 1}/{len(items)}] {items[k]['batch']} {items[k]['task_name']}: "
                 f"{r['wall_s']:.0f} s{what}")  # fmt: skip

        done = dispatch(run_task, items, ex, progress)
    rows = [x for r in done for x in r["rows"]]
    info.update(
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0 + select_cpu + _elsewhere_cpu_s(done),
        load_end=os.getloadavg(),
    )
    if args.raw:
        import pickle

        args.raw.write_bytes(pickle.dumps((rows, plan, info)))
    return _emit(analyse(rows, plan, info), args)


def _emit(st: Study, args) -> Study:
    text = markdown(st)
    rows = st.rows
    if str(args.out) == "-":
        print(text)
    else:
        write_section(args.out, text)
        write_csv(args.csv, rows)
        study_figures(args.figures, st.sweeps, st.aggs)
        _log(f"wrote {args.out}, {args.csv}, {args.figures}/compare_*.png")
    return st


if __name__ == "__main__":
    main()
