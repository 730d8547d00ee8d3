"""The comparison benchmark of experiment A (``benchmarks/compare_methods.py``): its paired
ratios and bootstrap against cases with known answers, and the benchmark itself on a small
batch. No test here asserts an ordering between methods: that is what the study measures."""

from __future__ import annotations

import csv
import itertools
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import compare_methods as cm  # noqa: E402

from vismem.report.figures.study import study_figures  # noqa: E402
from vismem.study.stats import bootstrap_medians, median_ci, paired_ratios  # noqa: E402


def test_paired_ratios_pair_only_tasks_both_converged():
    a = np.array([2.0, 4.0, 6.0, np.nan, 9.0, 5.0])
    b = np.array([1.0, 2.0, 3.0, 1.0, 3.0, 0.0])
    ok = np.array([True, True, True, True, False, True])
    # task 3: NaN value; task 4: not converged; task 5: zero reference
    np.testing.assert_array_equal(paired_ratios(a, b, ok), [2.0, 2.0, 2.0])
    e = median_ci(paired_ratios(a, b, ok))
    assert (e.median, e.lo, e.hi, e.n) == (2.0, 2.0, 2.0, 3)
    assert not e.below(2.0) and e.below(2.1)


def test_bootstrap_medians_follow_the_exact_resampling_distribution():
    # the median of 3 values drawn with replacement from (1, 2, 5): all 27 draws equally
    # likely, so P(1) = P(5) = 7/27 (at least two of one end) and P(2) = 13/27
    x = np.array([1.0, 2.0, 5.0])
    exact = {}
    for draw in itertools.product(x, repeat=3):
        m = float(np.median(draw))
        exact[m] = exact.get(m, 0) + 1 / 27
    assert exact == pytest.approx({1.0: 7 / 27, 2.0: 13 / 27, 5.0: 7 / 27})
    m = bootstrap_medians(x, n_boot=40000, seed=3)
    for v, p in exact.items():
        assert np.mean(m == v) == pytest.approx(p, abs=0.01)
    e = median_ci(x, n_boot=40000)
    assert (e.median, e.lo, e.hi) == (2.0, 1.0, 5.0)


def test_median_ci_matches_the_normal_theory_on_a_large_sample():
    # the median of n normal values has standard error sqrt(pi/2) σ / sqrt(n): a 95 %
    # interval of half-width 1.96 of that (±0.0346 for n = 5000, σ = 1)
    x = np.random.default_rng(7).normal(10.0, 1.0, 5000)
    e = median_ci(x, n_boot=2000)
    half = 1.96 * math.sqrt(math.pi / 2) / math.sqrt(len(x))
    assert (e.hi - e.lo) / 2 == pytest.approx(half, rel=0.15)
    assert e.lo < 10.0 < e.hi
    assert median_ci(np.array([])).n == 0 and not median_ci(np.array([])).finite()


def test_write_section_keeps_the_text_around_it(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("# Title\n\nhand-written\n")
    cm.write_section(doc, "table 1")
    assert doc.read_text().startswith("# Title\n\nhand-written\n")
    doc.write_text(doc.read_text() + "\nafter\n")
    cm.write_section(doc, "table 2")
    text = doc.read_text()
    assert "table 2" in text and "table 1" not in text
    assert text.startswith("# Title") and text.rstrip().endswith("after")


def test_variant_names_parse():
    s = cm.parse_variant("ibvs-switching+ibvs_switching.switch_min_points=8")
    assert s.method == "ibvs-switching"
    assert s.overrides == (("ibvs_switching", "switch_min_points", 8),)
    assert cm.parse_variant("potential-lookahead50").overrides == (
        ("servo", "potential.lookahead", 0.5),
    )
    with pytest.raises(ValueError):
        cm.parse_variant("nonsense")


#: a variant named on the command line (a config override: no law prototype needed)
VARIANT = "ibvs-switching+ibvs_switching.switch_min_points=10"


@pytest.mark.slow
def test_benchmark_on_a_small_batch(paper_workspace, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(paper_workspace, ws, ignore=shutil.ignore_patterns("paths", "runs"))
    n = 5
    st = cm.main([
        "--batch-n", str(n), "--crossing-n", "0", "--no-paper", "--robot", "free",
        "--jobs", "2", "--variants", VARIANT, "--sweep", "20",
        "--workspace", str(ws), "--out", str(tmp_path / "A.md"),
        "--csv", str(tmp_path / "A.csv"), "--figures", str(tmp_path / "fig"),
    ])  # fmt: skip
    labels = [s.label for s in st.plan.methods] + [VARIANT]
    tasks = sorted({r["task"] for r in st.rows})
    assert len(tasks) == n
    # one row per task and label at the profile of the variants (every method runs there)
    study = [r for r in st.rows if r["profile"] == st.plan.study_profile]
    assert sorted((r["task"], r["label"]) for r in study) == sorted(
        itertools.product(tasks, labels)
    )
    pot = [r for r in st.rows if r["label"] == "potential"]
    assert all(r["converged"] for r in pot), [(r["task"], r["reason"]) for r in pot]
    for r in st.rows:
        for k in ("pp_path_px", "pp_true_px", "path_3d_m", "rotation_deg", "max_tilt_deg",
                  "to_views_px"):  # fmt: skip
            assert math.isfinite(r[k]) and r[k] >= 0, (r["task"], r["label"], k, r[k])
        if r["converged"]:
            assert math.isfinite(r["time_s"]) and r["time_s"] > 0
            assert math.isfinite(r["handover_mm"]) and r["handover_step"] >= 0
            # the estimated and the ground-truth pp paths are the same measure
            assert r["pp_path_px"] == pytest.approx(r["pp_true_px"], rel=0.02)
    for A in st.aggs.values():
        assert [a.label for a in A] == labels[: len(A)]
        for a in A:
            assert a.n == n
            if a.converged:
                assert all(math.isfinite(v) for v in a.medians.values()), a
                assert all(e.finite() for e in a.ratios.values()), a
        ref = next(a for a in A if a.label == "potential")
        assert all((e.median, e.lo, e.hi) == (1.0, 1.0, 1.0) for e in ref.ratios.values())
    assert st.sweeps["batch"][0]["potential"].finite()
    with (tmp_path / "A.csv").open() as f:
        assert len(list(csv.DictReader(f))) == len(st.rows)
    text = (tmp_path / "A.md").read_text()
    assert all(f"| {lab} |" in text for lab in labels)
    assert (tmp_path / "fig" / "compare_ratios.png").stat().st_size > 0
    assert (tmp_path / "fig" / "compare_sweep.png").stat().st_size > 0


def test_with_key_sets_nested_and_moved_keys():
    from vismem.config import load_config

    cfg = load_config(ROOT / "configs" / "paper.yaml")
    spec = cm.Spec(
        "x", "potential", (("servo", "n_m", 11), ("ibvs_switching", "switch_min_points", 9))
    )
    out = cm.configured(cfg, spec, "native", "free", 3)
    servo = out.servo
    n_m = servo.n_m if hasattr(servo, "n_m") else servo.perception.n_m
    assert n_m == 11 and out.ibvs_switching.switch_min_points == 9
    assert out.robot.kind == "free" and out.loop.seed == 3
    with pytest.raises(KeyError):
        cm.with_key(cfg.servo, "no_such_key", 1, "servo")
    # the registered variants are options of the potential law
    core = cm.configured(cfg, cm.VARIANTS["potential-core25"], "native", "free", 0)
    ahead = cm.configured(cfg, cm.VARIANTS["potential-lookahead100"], "native", "free", 0)
    assert core.servo.potential.core_fraction == 0.25 and core.servo.potential.lookahead == 0
    assert ahead.servo.potential.lookahead == 1.0 and ahead.servo.potential.core_fraction == 1


def _row(task, label, pp, converged=True, min_visible=20, blind=0, threshold=""):
    return {
        "batch": "batch", "task": task, "seed": 0, "n_images": 4, "label": label,
        "method": label.split(" ")[0], "threshold": threshold, "profile": "native",
        "robot": "free", "converged": converged, "reason": "converged" if converged else "stall",
        "steps": 100, "time_s": 4.0 if converged else math.nan, "pp_path_px": pp,
        "pp_true_px": pp, "path_3d_m": pp / 2000, "rotation_deg": 10.0, "max_tilt_deg": 3.0,
        "min_visible": min_visible, "blind_steps": blind, "handover_mm": 50.0,
        "handover_deg": 1.0, "handover_step": 50, "to_views_px": 20.0, "final_error_mm": 0.1,
        "final_error_deg": 0.01, "wall_s": 1.0,
    }  # fmt: skip


def test_analysis_on_rows_with_known_answers(tmp_path):
    tasks = [f"t{k}" for k in range(6)]
    rows = []
    for k, t in enumerate(tasks):
        base = 1000.0 + 100 * k
        rows += [
            _row(t, "potential", base),
            _row(t, "ibvs-sequential", 1.1 * base),
            _row(t, "ibvs-switching", 0.9 * base),
            # N = 8: shorter still, but fails on one task; N = 10 converges everywhere
            _row(t, "ibvs-switching N=8", 0.8 * base, converged=k != 0),
            _row(t, "ibvs-switching N=10", 0.85 * base),
            _row(t, "potential N=8", base),
            _row(t, "potential N=10", base),
            # a variant 0.8 of the potential: 0.8 / 0.85 of switching at N = 10
            _row(t, "potential-x", 0.8 * base),
            # one that loses the view once
            _row(t, "potential-y", 0.7 * base, min_visible=12 if k == 2 else 20),
        ]
    plan = cm.RunPlan(
        methods=tuple(cm.Spec(m, m) for m in cm.METHODS),
        variants=(cm.Spec("potential-x", "potential"), cm.Spec("potential-y", "potential")),
        sweep=tuple(cm.sweep_specs((8, 10, 20))),
        profiles=("native",),
        study_profile="native",
    )
    st = cm.analyse(rows, plan, {})
    A = {a.label: a for a in st.aggs["batch, native"]}
    assert A["ibvs-sequential"].ratios["pp_path_px"].median == pytest.approx(1.1)
    assert A["ibvs-switching"].ratios["path_3d_m"].median == pytest.approx(0.9)
    assert A["potential-x"].medians["pp_path_px"] == pytest.approx(0.8 * 1250)
    sw = {s["N"]: s for s in st.sweeps["batch"]}
    assert sw[8]["ibvs-switching fail"] == pytest.approx(1 / 6)
    assert sw[10]["ratio"].median == pytest.approx(1 / 0.85)
    # the shortest converging threshold: N = 8 fails once, so N = 10 (shorter than 20)
    assert st.n_star["batch"] == 10
    V = {v["label"]: v for v in st.verdicts["batch"]}
    assert V["potential-x"]["vs_switching"].median == pytest.approx(0.8 / 0.85)
    assert V["potential-x"]["ships"]
    assert not V["potential-y"]["visibility"] and not V["potential-y"]["ships"]
    info = {
        "command": "test", "date": "-", "cpu": "-", "nproc": 2, "python": "-", "commit": "-",
        "dirty": "", "jobs": 1, "wall_s": 1.0, "cpu_s": 1.0, "load": (1.0,), "load_end": (1.0,),
        "robot": "free",
    }  # fmt: skip
    text = cm.markdown(cm.analyse(rows, plan, info))
    assert "| batch | potential-x | yes | yes | 100 % | 0.941 [0.941, 0.941] vs" in text
    written = study_figures(tmp_path, st.sweeps, st.aggs)
    assert [p.name for p in written] == ["compare_sweep.png", "compare_ratios.png"]


def test_core_sets_keep_the_points_nearest_the_centroid():
    from types import SimpleNamespace

    from vismem.servo.potential_law import core_sets

    # one set of 9 points in ψ1 (a 3×3 grid, 100 px apart, centred at (320, 240)) in a
    # 640×480 image with no margins; by distance to the centroid: the centre (4), then its
    # neighbours in index order (1, 3, 5, 7), then the corners
    g = np.arange(9)
    uv = np.array([[320 + 100 * i, 240 + 100 * j] for i in (-1, 0, 1) for j in (-1, 0, 1)], float)
    pts = SimpleNamespace(
        N=1,
        in_M=np.ones((1, 9), bool),
        path=SimpleNamespace(images=[None, SimpleNamespace(size=(640, 480))]),
        uv=lambda i, gg: uv[gg],
    )
    full = core_sets(pts, (0, 0, 0, 0), 1, 1.0)
    assert full[0].all()
    # 1 % of 640×480 = 3072 px² admits only a zero-area box: the centre and its first
    # neighbour (a segment); the next one makes it 100×100
    tiny = core_sets(pts, (0, 0, 0, 0), 1, 0.01)
    np.testing.assert_array_equal(np.flatnonzero(tiny[0]), [1, 4])
    # 100×100 = 10000 px² ≤ 3.3 % of the image: three points
    assert core_sets(pts, (0, 0, 0, 0), 1, 0.033)[0].sum() == 3
    # at least n_min points whatever the budget
    assert core_sets(pts, (0, 0, 0, 0), 5, 0.01)[0].sum() == 5
    assert g.size == 9
