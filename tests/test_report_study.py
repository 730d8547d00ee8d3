"""``vismem report --study CSV``: experiment A over the batches, computed from the study's
CSV (vismem/study/rows.py) by the analysis ``make compare`` uses, on a synthetic CSV whose
ratios are known; and a bad CSV refused with exit 2 before anything is written."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from report_fixtures import TASK, make_workspace
from test_report import parse
from typer.testing import CliRunner

from vismem.errors import BadInput
from vismem.study.analysis import Design, analyse
from vismem.study.rows import COLUMNS, read_csv, write_csv


def _row(task, label, pp, converged=True, threshold=None, batch="batch", method=None):
    return {
        "batch": batch, "task": task, "seed": 0, "n_images": 4, "label": label,
        "method": method or label.split(" ")[0], "threshold": threshold, "profile": "native",
        "robot": "free", "converged": converged, "reason": "converged" if converged else "stall",
        "steps": 100, "time_s": 4.0 if converged else math.nan, "pp_path_px": pp,
        "pp_true_px": pp, "path_3d_m": pp / 2000, "rotation_deg": 10.0, "max_tilt_deg": 3.0,
        "min_visible": 20, "blind_steps": 0, "handover_mm": 50.0 if converged else math.nan,
        "handover_deg": 1.0, "handover_step": 50, "to_views_px": 20.0, "final_error_mm": 0.1,
        "final_error_deg": 0.01, "wall_s": 1.0 / 3,
    }  # fmt: skip


def study_rows() -> list[dict]:
    """Six tasks: ibvs-sequential 1.1 × the potential's pp path on each, ibvs-switching 0.9 ×
    (failing on t0), a variant 0.8 ×; the sweep at N = 8 and 10 (20 is the default runs)."""
    rows = [_row("paper", "potential", 1500.0, batch="paper")]
    for k in range(6):
        t, base = f"t{k}", 1000.0 + 100 * k
        rows += [
            _row(t, "potential", base),
            _row(t, "ibvs-sequential", 1.1 * base),
            _row(t, "ibvs-switching", 0.9 * base, converged=k != 0),
            _row(t, "potential-x", 0.8 * base, method="potential"),
        ]
        for N in (8, 10):
            rows += [
                _row(t, f"potential N={N}", base, threshold=N),
                _row(t, f"ibvs-switching N={N}", 0.5 * base, threshold=N),
            ]
    return rows


def test_the_csv_reads_back_the_rows_and_their_design(tmp_path):
    rows = study_rows()
    p = tmp_path / "A.csv"
    write_csv(p, rows)
    back = read_csv(p)
    assert len(back) == len(rows)
    for a, b in zip(rows, back, strict=True):
        assert set(b) == set(COLUMNS)
        for k, v in a.items():
            if isinstance(v, float) and math.isnan(v):
                assert math.isnan(b[k]), k
            else:
                # exact, and of the same type (bool stays bool, the empty threshold None)
                assert b[k] == v and type(b[k]) is type(v), (k, v, b[k])
    d = Design.from_rows(back)
    assert d == Design(
        methods=("potential", "ibvs-sequential", "ibvs-switching"),
        variants=("potential-x",),
        thresholds=(8, 10, 20),
        profiles=("native",),
        study_profile="native",
        sweep_batches=("batch",),
    )
    A = {a.label: a for a in analyse(back).aggs["batch, native"]}
    assert A["ibvs-sequential"].ratios["pp_path_px"].median == pytest.approx(1.1)
    assert (A["ibvs-switching"].converged, A["ibvs-switching"].n) == (5, 6)
    # the sweep's "ibvs-switching N=20" is the default run
    assert analyse(back).sweeps["batch"][2]["ratio"].median == pytest.approx(1 / 0.9)


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    return make_workspace(tmp_path_factory.mktemp("study") / "ws", rotated=False, base=False)


def _snapshot(root: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in root.rglob("*")}


def test_report_with_study_shows_both_figures_and_the_ratios(ws, tmp_path):
    from vismem.cli.main import app

    csv = tmp_path / "EXPERIMENT-A.csv"
    write_csv(csv, study_rows())
    out = tmp_path / "report"
    res = CliRunner().invoke(
        app, ["report", "-w", str(ws.root), "--task", TASK, "--out", str(out), "-q",
              "--study", str(csv)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    page = parse(out / "index.html")
    assert not page.errors and not page.stack
    assert {"study", "study-ratios", "study-sweep"} <= page.ids
    srcs = {v for t, v in page.links if t == "img"}
    assert {"compare_ratios.png", "compare_sweep.png"} <= srcs
    for name in ("compare_ratios.png", "compare_sweep.png"):
        assert (out / name).stat().st_size > 5000
    assert ("a", "#study") in page.links and ("a", "study.csv") in page.links
    assert (out / "study.csv").read_bytes() == csv.read_bytes()
    cells = {(c["method"], c["key"]): c for c in page.cells if c["table"] == "study-batch-native"}
    seq = cells["ibvs-sequential", "ratio_pp_path_px"]
    assert float(seq["value"]) == pytest.approx(1.1) and seq["text"] == "1.100 [1.100, 1.100]"
    assert float(cells["ibvs-switching", "ratio_path_3d_m"]["value"]) == pytest.approx(0.9)
    assert cells["ibvs-switching", "converged"]["text"] == "5/6"
    assert cells["potential-x", "ratio_pp_path_px"]["text"] == "0.800 [0.800, 0.800]"
    text = " ".join(" ".join(page.text).split())
    # the sweep: potential / switching at N = 8 is 1 / 0.5 on every task
    assert "N = 8: 2.00 [2.00, 2.00]" in text
    assert "Experiment A over the batches" in text


@pytest.mark.parametrize(
    "problem, expected",
    [
        ("missing column", r"lacks the column pp_path_px"),
        ("bad number", r"line 3, column time_s: 'fast': expected a number"),
        ("bad boolean", r"line 2, column converged: 'yes': expected True or False"),
        ("short row", r"line 2 has 5 fields, the header 27"),
        ("not a file", r"no such file"),
        ("empty", r"the file is empty"),
        ("another file", r"lacks 27 of the 27 columns \(batch, task, seed, n_images, …\)"),
        ("not UTF-8", r"not UTF-8 text"),
    ],
)
def test_a_bad_study_csv_exits_2_and_changes_nothing(ws, tmp_path, problem, expected):
    from vismem.cli.main import app

    csv = tmp_path / "bad.csv"
    write_csv(csv, study_rows()[:4])
    lines = csv.read_text().splitlines()
    if problem == "missing column":
        cols = lines[0].split(",")
        k = cols.index("pp_path_px")
        lines = [",".join(x for j, x in enumerate(line.split(",")) if j != k) for line in lines]
    elif problem == "bad number":
        lines[2] = lines[2].replace(",4.0,", ",fast,", 1)
    elif problem == "bad boolean":
        lines[1] = lines[1].replace(",True,", ",yes,", 1)
    elif problem == "short row":
        lines[1] = ",".join(lines[1].split(",")[:5])
    elif problem == "empty":
        lines = []
    elif problem == "another file":
        lines = ["x,y", "1,2"]
    csv.write_text("\n".join(lines) + "\n")
    if problem == "not UTF-8":
        csv.write_bytes(csv.read_bytes().replace(b"potential", b"potential\xff", 1))
    if problem == "not a file":
        csv.unlink()
    before = _snapshot(ws.root)
    res = CliRunner().invoke(app, ["report", "-w", str(ws.root), "--study", str(csv)])
    assert res.exit_code == 2, res.output
    message = " ".join(res.stderr.split())
    assert message.startswith(f"error: {csv}:") and "--study expects" in message
    assert re.search(expected, message), message
    assert "Traceback" not in res.output and len(res.stderr.strip().split("\n\n")) == 1
    assert _snapshot(ws.root) == before, "the workspace changed"
    with pytest.raises(BadInput):
        read_csv(csv)
