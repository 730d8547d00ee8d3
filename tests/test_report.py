"""The report stage: built from a small synthetic workspace (tests/report_fixtures.py)."""

from __future__ import annotations

import json
import os
import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from report_fixtures import ROTATED_TASK, TASK, make_workspace, synthetic_path, synthetic_run
from typer.testing import CliRunner

from vismem.artefacts import write_artefact
from vismem.errors import ArtefactError
from vismem.report import loading, metrics, publish
from vismem.report.figures import build_beyond, figure
from vismem.run_io import read_run, write_run
from vismem.stages import report

VOID = {"meta", "img", "br", "hr", "link", "input", "source", "col", "area", "base", "wbr"}


class Page(HTMLParser):
    """Collects links, ids, tables and checks that every element is closed in order."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.links: list[tuple[str, str]] = []
        self.ids: set[str] = set()
        self.cells: list[dict] = []  # td with data-key: {method, key, value, text, table}
        self._table: list[str | None] = []
        self._row_method: str | None = None
        self._cell: dict | None = None
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
        for key in ("src", "href"):
            if key in a:
                self.links.append((tag, a[key]))
        if tag == "table":
            self._table.append(a.get("id"))
        if tag == "tr":
            self._row_method = a.get("data-method")
        if tag == "td" and "data-key" in a:
            self._cell = {
                "table": self._table[-1] if self._table else None,
                "method": self._row_method,
                "key": a["data-key"],
                "value": a.get("data-value"),
                "text": "",
            }
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
            return
        self.stack.pop()
        if tag == "table":
            self._table.pop()
        if tag == "td" and self._cell is not None:
            self.cells.append(self._cell)
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell["text"] += data


def parse(index: Path) -> Page:
    page = Page()
    page.feed(index.read_text(encoding="utf-8"))
    page.close()
    return page


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The full fixture workspace (3 methods, experiment B, simulated base) and its report."""
    ws = make_workspace(tmp_path_factory.mktemp("full") / "ws")
    index = report.run(ws.root, TASK)
    return ws, index


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A workspace without base or rotated task: the proposed method and a failing baseline."""
    ws = make_workspace(
        tmp_path_factory.mktemp("small") / "ws",
        rotated=False,
        base=False,
        methods=("potential", "ibvs-switching"),
        failed=("ibvs-switching",),
    )
    return ws


# ------------------------------------------------------------------ the page and its files
def test_every_figure_and_link_exists_and_the_html_is_well_formed(built):
    ws, index = built
    assert index == ws.report / "index.html"
    folder = index.parent
    for name in figure.FIGURES.values():
        assert (folder / name).stat().st_size > 1000, name
    page = parse(index)
    assert not page.errors and not page.stack, (page.errors, page.stack)
    assert "study" not in page.ids, "experiment A over the batches needs --study"
    srcs = [v for t, v in page.links if t == "img"]
    assert {Path(s).name for s in srcs} >= set(figure.FIGURES.values())
    for _, link in page.links:
        assert "://" not in link and not link.startswith("//"), f"external link {link}"
        if link.startswith("#"):
            assert link[1:] in page.ids, f"broken anchor {link}"
            continue
        target = (folder / link).resolve()
        assert target.is_relative_to(folder.resolve()), link
        assert target.is_file() and target.stat().st_size > 0, f"broken link {link}"
    # the SVG beside the line plots is linked, the 3D/texture ones have none
    assert (folder / "fig7_methods.svg").is_file()
    assert not (folder / "traj3d.svg").exists()
    assert not list(folder.parent.glob(".report.*")), "temporary folder left behind"


def test_metrics_table_equals_the_run_artefacts(built):
    ws, index = built
    page = parse(index)
    runs = {m: read_run(ws.run(TASK, m)) for m in loading.METHODS}
    cells = [c for c in page.cells if c["table"] == "metrics"]
    assert {c["method"] for c in cells} == set(loading.METHODS)
    checked = 0
    for c in cells:
        value = runs[c["method"]].summary[c["key"]]
        assert c["text"] == metrics.fmt(value)
        if isinstance(value, bool):
            assert c["value"] == ("true" if value else "false")
        elif isinstance(value, int | float):
            assert float(c["value"]) == float(value)  # exact: the repr round-trips
            checked += 1
    assert checked >= 3 * 8
    # the ratios are baseline / proposed of those very numbers
    ratio_cells = [c for c in page.cells if c["table"] == "metrics-ratios"]
    assert len(ratio_cells) == 2 * len(metrics.RATIO_COLUMNS)
    p = runs["potential"].summary
    for c in ratio_cells:
        b = runs[c["method"]].summary[c["key"]]
        if p[c["key"]] == 0:
            assert c["value"] is None and c["text"] == "—"
        else:
            assert float(c["value"]) == pytest.approx(b / p[c["key"]], rel=1e-12)
    # and metrics.json carries the same numbers for scripts
    js = json.loads((index.parent / "metrics.json").read_text())
    for m, r in runs.items():
        for k, v in r.summary.items():
            assert js["runs"][m][k] == v


def test_failed_run_is_shown_with_its_reason_and_where_it_stopped(built):
    ws, index = built
    failed = read_run(ws.run(TASK, "ibvs-switching"))
    assert failed.summary["converged"] is False
    text = " ".join(parse(index).text)
    html_text = index.read_text()
    assert failed.summary["reason"] in text
    assert f"It stopped after {failed.summary['steps']} steps" in text
    last = failed.w_T_c[-1][:3, 3]
    assert f"({last[0]:.3f}, {last[1]:.3f}, {last[2]:.3f}) m" in text
    assert "class='failed' data-method='ibvs-switching'" in html_text


def test_experiment_b_section_and_numbers(built):
    ws, index = built
    text = " ".join(parse(index).text)
    assert f"Task {TASK} against {ROTATED_TASK}" in text or ROTATED_TASK in text
    js = json.loads((index.parent / "metrics.json").read_text())
    b = js["experiment_b"]
    # the fixture's proposed trajectory ignores the rotations exactly; the baselines turn
    assert b["potential"]["mean_distance_mm"] == pytest.approx(0.0, abs=1e-9)
    seq = b["ibvs-sequential"]["rotation_deg"]
    assert seq[1] > seq[0] + 300
    assert "within the 1 % bound" in text


# ------------------------------------------------------------------ the numbers computed here
def test_trajectory_distance_known_answers():
    s = np.linspace(0, 1, 50)
    a = np.c_[s, np.zeros_like(s), np.zeros_like(s)]
    b = a + [0.0, 0.01, 0.0]
    assert metrics.trajectory_distance(a, b) == pytest.approx(0.01)
    # sampled differently, the same line is at distance 0
    c = np.c_[np.linspace(0, 1, 7), np.zeros(7), np.zeros(7)]
    assert metrics.trajectory_distance(a, c) == pytest.approx(0.0, abs=1e-12)
    # a point beyond the end of a segment is measured to the end point
    d = metrics._point_to_polyline(np.array([[2.0, 0.0, 0.0]]), a)
    assert d[0] == pytest.approx(1.0)


def test_rotation_over_time_from_ground_truth(built):
    ws, _ = built
    run = read_run(ws.run(ROTATED_TASK, "ibvs-sequential"))
    t, rot = metrics.rotation_over_time(run)
    assert len(t) == len(rot) == len(run.w_T_c)
    assert np.all(np.diff(rot) >= 0)
    assert rot[-1] == pytest.approx(run.summary["rotation_deg"], rel=1e-6)


def test_servo_params_from_attrs_config_or_defaults(built):
    ws, _ = built
    run = read_run(ws.run(TASK, "potential"))
    k, t, C, src = loading.servo_params(run, (640, 480))
    assert (k, t) == (0.05, 0.5) and C == (40.0, 599.0, 40.0, 439.0) and "config" in src
    run.extra["C_free"] = [10, 600, 20, 400]
    run.extra["config_yaml"] = "servo: {k: 0.1}\n"
    k, t, C, src = loading.servo_params(run, (640, 480))
    assert k == 0.1 and t == loading.DEFAULT_T and C == (10.0, 600.0, 20.0, 400.0)
    assert "defaults: t = 0.5" in src
    run.extra.pop("C_free")
    run.extra["config_yaml"] = ""
    k, t, C, src = loading.servo_params(run, (320, 240))
    assert (k, t) == (loading.DEFAULT_K, loading.DEFAULT_T)
    assert C == (40.0, 279.0, 40.0, 199.0) and src.startswith("defaults")
    # a config that groups the controller's keys by part (servo.perception, .potential, …)
    run.extra["config_yaml"] = (
        "servo: {perception: {c_free_margin_px: [10, 20, 30, 40]}, potential: {k: 0.2, n_m: 7}}\n"
    )
    k, t, C, src = loading.servo_params(run, (320, 240))
    assert (k, t) == (0.2, loading.DEFAULT_T) and C == (10.0, 299.0, 30.0, 199.0)
    assert loading.lookup_int(run, ("N_M", "n_m")) == 7


def test_fmt():
    assert metrics.fmt(True) == "yes" and metrics.fmt(False) == "no"
    assert metrics.fmt(12) == "12" and metrics.fmt(1234.56) == "1235"
    assert metrics.fmt(0.84169) == "0.8417" and metrics.fmt(float("nan")) == "—"
    assert metrics.fmt(None) == "—"


# ------------------------------------------------------------------ task discovery
def test_partner_rules(tmp_path, built):
    ws, _ = built
    assert loading.find_partner(ws, TASK) == (TASK, ROTATED_TASK)
    assert loading.find_partner(ws, ROTATED_TASK) == (TASK, ROTATED_TASK)
    assert loading.resolve_task(ws, None) == TASK  # the unrotated one
    with pytest.raises(ArtefactError, match="--rotated-task nope"):
        loading.find_partner(ws, TASK, "nope")
    # another name: found by its rotations and its identical image names
    ws2 = type(ws)(tmp_path / "ws2")
    (ws2.root / "paths").mkdir(parents=True)
    shutil.copy(ws.path(TASK), ws2.path("exp"))
    shutil.copy(ws.path(ROTATED_TASK), ws2.path("exp-b"))
    assert loading.find_partner(ws2, "exp") == ("exp", "exp-b")
    assert loading.find_partner(ws2, "exp-b") == ("exp", "exp-b")
    assert loading.resolve_task(ws2, None) == "exp"


# ------------------------------------------------------------------ errors and atomicity
def test_missing_artefacts_name_the_file_and_the_command(tmp_path, small):
    with pytest.raises(ArtefactError, match="vismem plan-path"):
        report.run(tmp_path / "empty")
    with pytest.raises(ArtefactError, match=r"paths/other\.h5.*vismem plan-path"):
        report.run(small.root, "other")
    ws = make_workspace(tmp_path / "nopot", rotated=False, base=False, methods=("ibvs-switching",))
    with pytest.raises(ArtefactError, match=r"runs/paper/potential\.h5.*vismem servo-sim"):
        report.run(ws.root, TASK)
    assert not (ws.root / "report").exists()


def test_small_workspace_via_cli_escapes_text_and_replaces_atomically(small, monkeypatch):
    from vismem.cli.main import app

    ws = small
    # a reason with markup must be shown as text
    run = read_run(ws.run(TASK, "ibvs-switching"))
    run.summary["reason"] = "lost <script>alert(1)</script> & stopped"
    with write_artefact(ws.run(TASK, "ibvs-switching"), "vismem.run", overwrite=True) as f:
        write_run(f, run)
    # an older report (marked as such) is replaced as a whole
    ws.report.mkdir()
    (ws.report / publish.MARKER).write_text("")
    (ws.report / "stale.txt").write_text("from an older report")
    # without --overwrite an existing report is refused, and left as it was
    res = CliRunner().invoke(app, ["report", "-w", str(ws.root), "--json", "-q"])
    assert res.exit_code == 2 and "--overwrite" in res.stderr
    assert (ws.report / "stale.txt").exists() and not (ws.report / "index.html").exists()
    res = CliRunner().invoke(app, ["report", "-w", str(ws.root), "--json", "-q", "--overwrite"])
    assert res.exit_code == 0, res.output
    index = ws.report / "index.html"
    assert not (ws.report / "stale.txt").exists()
    assert json.loads(res.stdout) == {"stage": "report", "report": str(index)}
    src = index.read_text()
    assert "<script>" not in src and "&lt;script&gt;alert(1)&lt;/script&gt; &amp; stopped" in src
    page = parse(index)
    assert not page.errors
    # no base: the page says so instead of failing, the animation is drawn on blank frames
    assert "No simulated base" in " ".join(page.text)
    assert (index.parent / "anim_potential.gif").stat().st_size > 0
    assert "Fig. 8 needs a task whose path has rotated images" in " ".join(page.text)

    # a failure mid-build leaves the previous report untouched and no temporary folder
    stale = index.parent / "stale.txt"
    stale.write_text("from an older report")
    before = index.read_text()
    from vismem.report.figures import paper

    def boom(*a, **k):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(paper, "fig5_points", boom)
    with pytest.raises(RuntimeError):
        report.run(ws.root, TASK, overwrite=True)
    assert index.read_text() == before and stale.exists()
    assert not [p for p in ws.root.iterdir() if p.name.startswith(".report")]


# ------------------------------------------------------------------ figures alone
def test_animation_fallback_writes_png_frames(tmp_path):
    from vismem.report.figures.animation import animation

    frames = [np.full((48, 64), 100 + 40 * i, np.uint8) for i in range(3)]
    pts = [np.array([[10.0, 10.0], [30.0, 20.0]])] * 3
    files = animation(
        tmp_path / "a.gif", frames, tracked_uv=pts, predicted_uv=pts, C_free=(5, 58, 5, 42),
        size=(64, 48), titles=["0", "1", "2"], backend="png",
    )  # fmt: skip
    assert [p.name for p in files] == ["frame_000.png", "frame_001.png", "frame_002.png"]
    assert all(p.stat().st_size > 0 for p in files)
    gif = animation(
        tmp_path / "b.gif", frames, tracked_uv=pts, predicted_uv=pts, C_free=(5, 58, 5, 42),
        size=(64, 48), titles=["0", "1", "2"],
    )  # fmt: skip
    from PIL import Image

    with Image.open(gif[0]) as im:
        assert im.n_frames == 3


def test_gif_has_at_most_the_frame_budget(built):
    from PIL import Image

    ws, index = built
    run = read_run(ws.run(TASK, "potential"))
    with Image.open(index.parent / "anim_potential.gif") as im:
        assert im.n_frames == min(len(run.anim_steps), build_beyond.MAX_ANIM_FRAMES)


def test_an_extra_method_has_the_same_colour_in_every_process():
    import subprocess
    import sys

    code = "from vismem.report.figures.style import style; print(style('my-method')[0])"
    colours = {
        subprocess.run(
            [sys.executable, "-c", code],
            env={**os.environ, "PYTHONHASHSEED": seed},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for seed in ("1", "2", "3")
    }
    assert len(colours) == 1 and colours.pop().startswith("tab:")


def test_image_labels():
    from vismem.report.figures.style import image_label

    assert [image_label(i) for i in (0, 1, 25, 26, 27)] == ["a", "b", "z", "aa", "ab"]


# ------------------------------------------------------------------ CLI
def test_cli_bad_input_exit_code_and_help(tmp_path, small):
    from vismem.cli.main import app

    runner = CliRunner()
    res = runner.invoke(app, ["report", "-w", str(tmp_path / "none")])
    assert res.exit_code == 2
    assert "vismem plan-path" in " ".join(res.stderr.split()) and "Traceback" not in res.output
    res = runner.invoke(app, ["report", "--help"])
    assert res.exit_code == 0
    for opt in ("--workspace", "--task", "--out", "--rotated-task", "--study", "--overwrite",
                "--json"):  # fmt: skip
        assert opt in res.output
    precious = tmp_path / "mine"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    res = runner.invoke(app, ["report", "-w", str(small.root), "--out", str(precious)])
    assert res.exit_code == 2 and "not a vismem report" in " ".join(res.stderr.split())


def test_fixture_is_consistent():
    """The fixture's path homographies are the true ones: points of M_i map onto ψ_i's."""
    path, gt, P = synthetic_path()
    for i, pair in enumerate(path.pairs):
        uv_i = path.images[i].points_uv[pair.idx_i]
        uv_j = path.images[i + 1].points_uv[pair.idx_ip1]
        q = np.c_[uv_j, np.ones(len(uv_j))] @ pair.i_G_ip1.T
        assert np.allclose(q[:, :2] / q[:, 2:], uv_i, atol=1e-6)
    run = synthetic_run("potential", path, gt, P)
    assert run.summary["converged"] and run.summary["final_error_mm"] < 1e-6
