"""The HTML report: structure, self-containment, escaping, the pieces it computes, the results
folder, the ``report`` command, and rendering in a real browser (headless Chromium)."""

from __future__ import annotations

import argparse
import base64
import io
import json
import math
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from introspect._cli_report import add_parser
from introspect.errors import InputError
from introspect.evaluate import EvaluationResult, evaluate, seed_stability
from introspect.features import FeatureField, FeatureSpec
from introspect.labels import NAVIGATION_LABELS, LabelSet
from introspect.logs import write_logs
from introspect.model import BehaviourModel
from introspect.modelfile import save_model
from introspect.report import SECTIONS, build_report, label_colours, load_results, save_results
from introspect.report.analysis import (
    SUCCESS,
    RunsSummary,
    choose_runs,
    laser_obstacles,
    obstacle_points,
    run_outcome,
    sample_labels,
    transition_edges,
    u_matrix,
)
from introspect.simulate import simulate
from introspect.simulate.plot import BEHAVIOUR_COLOURS
from introspect.trajectories import Trajectories, Trajectory

CHROMIUM = "/usr/bin/chromium"

# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def runs() -> Trajectories:
    return simulate(10, seed=3)


@pytest.fixture(scope="module")
def model(runs: Trajectories) -> BehaviourModel:
    return BehaviourModel(map_dim=12, random_state=0).fit(runs)


@pytest.fixture(scope="module")
def result(runs: Trajectories) -> EvaluationResult:
    # two grid sizes, with and without splitting: the sweep figure has something to draw
    return evaluate(
        runs,
        folds=2,
        seeds=[0, 1],
        sizes=[8, 12],
        splitting=(True, False),
        methods=("introspect", "ceiling"),
        params={"map_dim": 12},
    )


class _Ui:
    def __init__(self) -> None:
        self.messages: list[str] = []

    def info(self, message: str) -> None:
        self.messages.append(message)


@pytest.fixture(scope="module")
def report_path(
    tmp_path_factory: pytest.TempPathFactory,
    runs: Trajectories,
    model: BehaviourModel,
    result: EvaluationResult,
) -> Path:
    """The full report, made the way a user makes it: files on disk and the report command."""
    folder = tmp_path_factory.mktemp("report")
    save_model(model, folder / "model")
    write_logs(runs, folder / "nav.parquet")
    save_results(result, folder / "results")
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_parser(sub, [])
    out = folder / "report.html"
    args = parser.parse_args(
        [
            "report",
            str(folder / "model"),
            "--logs",
            str(folder / "nav.parquet"),
            "--eval",
            str(folder / "results"),
            "--out",
            str(out),
        ]
    )
    ui = _Ui()
    assert args.run(args, ui) == 0
    assert ui.messages
    assert str(out) in ui.messages[-1]
    return out


class _Elements(HTMLParser):
    """Every start tag with its attributes, and the text of the document."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str]]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, {k: v or "" for k, v in attrs}))

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _parse(page: str) -> _Elements:
    parser = _Elements()
    parser.feed(page)
    parser.close()
    return parser


def _pngs(page: str) -> list[Image.Image]:
    images = []
    for tag, attrs in _parse(page).tags:
        if tag != "img":
            continue
        src = attrs.get("src", "")
        assert src.startswith("data:image/png;base64,"), src[:40]
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data, "an image with no bytes"
        image = Image.open(io.BytesIO(data))
        image.load()  # decodes the whole PNG; raises on a corrupt one
        assert image.format == "PNG"
        images.append(image)
    return images


# ---------------------------------------------------------------------------- structure


def test_every_section_is_present_once_in_order(report_path: Path) -> None:
    page = report_path.read_text(encoding="utf-8")
    ids = [attrs["id"] for tag, attrs in _parse(page).tags if tag == "section"]
    assert ids == [section_id for section_id, _ in SECTIONS]
    # the navigation links point at them
    hrefs = [attrs["href"] for tag, attrs in _parse(page).tags if tag == "a"]
    assert hrefs == [f"#{section_id}" for section_id, _ in SECTIONS]


def test_every_image_is_a_decodable_png(report_path: Path) -> None:
    page = report_path.read_text(encoding="utf-8")
    images = _pngs(page)
    # overview, data, map, state graph, code book, characteristic vectors, 3 runs,
    # sweep, confusion matrices
    assert len(images) == 11
    assert all(im.width > 100 and im.height > 100 for im in images)
    # a figure is not blank: its pixels vary
    assert all(np.asarray(im.convert("L")).std() > 5 for im in images)


def test_report_is_self_contained(report_path: Path) -> None:
    page = report_path.read_text(encoding="utf-8")
    elements = _parse(page)
    for tag, attrs in elements.tags:
        assert tag not in ("script", "link", "iframe", "object", "embed"), tag
        for name in ("src", "href", "action", "data", "srcset", "poster"):
            if name not in attrs:
                continue
            value = attrs[name].strip().lower()
            assert not value.startswith(("http:", "https:", "//", "file:", "ftp:")), (tag, value)
            if name == "href":
                assert value.startswith("#"), value
            if name == "src":
                assert value.startswith("data:image/png;base64,"), value[:40]
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", page), "a CSS url() to the network"
    assert "@import" not in page
    # the page forbids itself any load but inline style and data: images
    csp = [a for t, a in elements.tags if t == "meta" and a.get("http-equiv")]
    assert csp
    assert "default-src 'none'" in csp[0]["content"]


def test_report_shows_model_runs_and_evaluation(
    report_path: Path, model: BehaviourModel, runs: Trajectories, result: EvaluationResult
) -> None:
    text = " ".join(_parse(report_path.read_text(encoding="utf-8")).text)
    # every state of the model has a row in the evidence table
    for name in model.state_space_.names[1:-1]:
        assert re.search(rf"\b{re.escape(name)}\b", text)
    # the default choice of runs: the success of median duration, then the longest
    durations = {r.id: r.duration for r in runs}
    ranked = sorted(durations, key=lambda i: (durations[i], i))
    median = ranked[(len(ranked) - 1) // 2]
    longest = max(durations, key=lambda i: (durations[i], i))
    assert f"{median}: success of median duration" in text
    assert f"{longest}: longest run" in text
    # the summary table holds the evaluation's numbers
    row = result.summary().iloc[0]
    assert f"{row['accuracy_mean']:.3f} ± {row['accuracy_std']:.3f}" in text


def test_colours_are_one_per_label_and_consistent(report_path: Path) -> None:
    colours = label_colours(NAVIGATION_LABELS)
    for name in NAVIGATION_LABELS.names:
        assert colours[name] == BEHAVIOUR_COLOURS[name]
    assert len(set(colours.values())) == len(colours)
    other = label_colours(LabelSet(("approach", "grasp", "progress")))
    assert other["progress"] == BEHAVIOUR_COLOURS["progress"]
    assert len({other[n] for n in ("approach", "grasp", "progress")}) == 3
    # every chip of a label in the page has that label's colour
    page = report_path.read_text(encoding="utf-8")
    chips = re.findall(r'class="chip" style="background:(#[0-9a-f]{6});[^"]*">([^<]+)<', page)
    assert len(chips) > len(colours)
    for colour, label in chips:
        assert colours[label] == colour, label


def test_report_without_logs_or_results_says_what_to_pass(model: BehaviourModel) -> None:
    page = build_report(model)
    ids = [attrs["id"] for tag, attrs in _parse(page).tags if tag == "section"]
    assert ids == [section_id for section_id, _ in SECTIONS]
    assert page.count('class="missing"') == 3  # data, runs, evaluation
    assert "--logs LOGS" in page
    assert "--eval DIR" in page
    assert len(_pngs(page)) == 5  # overview, map, graph, code book, characteristic vectors


def test_report_of_a_kmeans_model_has_no_map(runs: Trajectories) -> None:
    kmeans = BehaviourModel(evidence="kmeans", n_evidence=6, random_state=0).fit(runs)
    page = build_report(kmeans)
    assert "found by k-means: there is no map to show" in page
    assert len(_pngs(page)) == 4  # overview, graph, code book, characteristic vectors


def test_text_is_escaped_and_logs_without_xy_skip_the_path(runs: Trajectories) -> None:
    # a task without positions: no x, y, so no path; run ids and title with markup
    keep = [c for c in runs.columns if c not in ("x", "y")]
    cols = [runs.column(c) for c in keep]
    renamed = tuple(
        Trajectory(f"<b>run&{k}</b>", r.t, r.raw[:, cols], r.labels, r.truth)
        for k, r in enumerate(runs.runs[:4])
    )
    data = Trajectories(renamed, tuple(keep), runs.label_set, runs.rate_hz)
    spec = FeatureSpec(
        (
            FeatureField("speed", "norm_mean", ("vx", "vy")),
            FeatureField("turn", "abs_mean", ("omega",)),
            FeatureField("front", "mean", ("laser_front",)),
            FeatureField("goal", "net_decrease", ("goal_dist",)),
        ),
        window=10,
    )
    small = BehaviourModel(feature_spec=spec, map_dim=8, random_state=0).fit(data)
    page = build_report(small, trajectories=data, n_runs=1, title="<script>alert('x')</script>")
    assert "<script>" not in page
    assert "<b>run" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;" in page
    assert "&lt;b&gt;run&amp;" in page
    assert "no x and y columns" in page
    assert len(_pngs(page)) == 5 + 1 + 1  # fixed figures, data, one run


def test_report_rejects_bad_options(model: BehaviourModel, runs: Trajectories) -> None:
    with pytest.raises(InputError, match=r"runs \['nope'\] are not in the logs"):
        build_report(model, trajectories=runs, runs=["nope"])
    other = Trajectories(runs.runs, runs.columns, LabelSet(("a", "b")), runs.rate_hz)
    with pytest.raises(InputError, match="not the model's"):
        build_report(model, trajectories=other)


# ---------------------------------------------------------------------------- computations


def test_u_matrix_equals_brute_force() -> None:
    rng = np.random.default_rng(5)
    dim, m = 5, 4
    w = rng.standard_normal((dim * dim, m))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    expected = np.zeros((dim, dim))
    for i in range(dim):
        for j in range(dim):
            angles = []
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if (di or dj) and 0 <= a < dim and 0 <= b < dim:
                        cos = float(w[i * dim + j] @ w[a * dim + b])
                        angles.append(math.degrees(math.acos(max(-1.0, min(1.0, cos)))))
            expected[i, j] = sum(angles) / len(angles)
    np.testing.assert_allclose(u_matrix(w, dim), expected, rtol=1e-12, atol=1e-10)
    # identical cells: no ridge at all; a 1x1 map has no neighbours
    np.testing.assert_allclose(u_matrix(np.tile(w[:1], (dim * dim, 1)), dim), 0.0, atol=1e-5)
    assert u_matrix(w[:1], 1).tolist() == [[0.0]]


def test_obstacle_points_by_hand() -> None:
    # robot at (1, 2) facing +y; 1 m ahead, 2 m at +45° (its front-left), nothing at -45°
    x, y, theta = np.array([1.0]), np.array([2.0]), np.array([math.pi / 2])
    ranges = np.array([[1.0, 2.0, 8.0]])
    bearings = np.array([0.0, math.pi / 4, -math.pi / 4])
    points = obstacle_points(x, y, theta, ranges, bearings, max_range=3.0)
    r = math.sqrt(2.0)
    np.testing.assert_allclose(points, [[1.0, 3.0], [1.0 - r, 2.0 + r]], atol=1e-12)
    assert obstacle_points(x, y, theta, np.array([[np.inf, np.nan, 3.0]]), bearings, 3.0).shape == (
        0,
        2,
    )


def test_laser_obstacles_follow_the_columns(runs: Trajectories) -> None:
    run = runs[0]
    points = laser_obstacles(run, runs.columns, max_range=3.0)
    assert points is not None
    cols = list(runs.columns)
    near = sum(
        int(np.sum(run.raw[:, cols.index(c)] < 3.0))
        for c in ("laser_front", "laser_left", "laser_right")
    )
    assert points.shape == (near, 2)
    no_theta = [c for c in cols if c != "theta"]
    assert laser_obstacles(run, no_theta) is None


def test_run_outcome_is_the_first_undesired_truth() -> None:
    t = np.arange(4) * 0.2
    raw = np.zeros((4, 1))
    labels = np.array(["nomark"] * 4)
    truth = np.array(["progress", "stuck", "collision", "collision"])
    run = Trajectory("a", t, raw, labels, truth)
    assert run_outcome(run, NAVIGATION_LABELS) == "stuck"
    fine = Trajectory("b", t, raw, labels, np.array(["progress"] * 4))
    assert run_outcome(fine, NAVIGATION_LABELS) == SUCCESS
    assert run_outcome(Trajectory("c", t, raw, labels), NAVIGATION_LABELS) is None
    assert run_outcome(fine, LabelSet(("progress",))) is None  # no undesired labels


def _summary(durations: list[float], outcomes: tuple[str, ...] | None) -> RunsSummary:
    n = len(durations)
    return RunsSummary(
        ids=tuple(f"r{k}" for k in range(n)),
        samples=np.full(n, 10, dtype=np.int64),
        durations=np.array(durations),
        rate_hz=5.0,
        columns=("x",),
        outcomes=outcomes,
        coverage=np.zeros(n),
        observer_shares={},
        truth_shares=None,
    )


def test_choose_runs_takes_a_success_a_failure_and_a_long_run() -> None:
    s = _summary(
        [10.0, 50.0, 30.0, 20.0, 40.0, 60.0],
        ("success", "collision", "success", "stuck", "success", "success"),
    )
    # successes r0 (10), r2 (30), r4 (40), r5 (60): median (lower) r2; failures r3 (20),
    # r1 (50): median (lower) r3; longest left r5
    chosen = choose_runs(s, 3)
    assert [(c.id, c.reason) for c in chosen] == [
        ("r2", "success of median duration"),
        ("r3", "failure (stuck)"),
        ("r5", "longest run"),
    ]
    # without outcomes: the median run, the longest, the shortest
    chosen = choose_runs(_summary([10.0, 50.0, 30.0, 20.0], None), 3)
    assert [c.id for c in chosen] == ["r3", "r1", "r0"]
    assert [c.id for c in choose_runs(s, 2, ["r4", "r0", "r4"])] == ["r4", "r0"]
    assert len(choose_runs(_summary([5.0, 6.0], None), 3)) == 2


def test_transition_edges_threshold_the_exit_share() -> None:
    trans = np.array(
        [
            [0.0, 0.7, 0.3, 0.0],
            [0.0, 0.9, 0.08, 0.02],
            [0.0, 0.01, 0.95, 0.04],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    edges = transition_edges(trans, threshold=0.25)
    expected = []
    for i in range(4):
        for j in range(4):
            if i != j and trans[i, i] < 1 and trans[i, j] / (1 - trans[i, i]) >= 0.25:
                expected.append((i, j))
    assert [(e.source, e.target) for e in edges] == expected == [(0, 1), (0, 2), (1, 2), (2, 3)]
    assert edges[2].probability == 0.08
    assert edges[2].share == pytest.approx(0.8)


def test_sample_labels_put_each_window_on_its_last_sample(
    runs: Trajectories, model: BehaviourModel
) -> None:
    explanation = model.explain(runs.subset([0]))[0]
    labels = sample_labels(runs[0], explanation)
    c = model.features_.spec_.window
    assert (labels[: c - 1] == "").all()
    assert labels[c - 1 :].tolist() == explanation.interpreted_labels.tolist()


# ---------------------------------------------------------------------------- results folder


def test_results_round_trip(tmp_path: Path, result: EvaluationResult) -> None:
    save_results(result, tmp_path / "res")
    names = sorted(p.name for p in (tmp_path / "res").iterdir())
    assert names == ["evaluation.json", "evidence.npz", "results.csv", "summary.csv"]
    back = load_results(tmp_path / "res")
    flat = [c for c in result.table.columns if c != "evidence"]
    pd.testing.assert_frame_equal(back.table[flat], result.table[flat])
    for a, b in zip(back.table["evidence"], result.table["evidence"], strict=True):
        assert (a is None and b is None) or np.array_equal(a, b)
    assert back.labels == result.labels
    assert back.confusion.keys() == result.confusion.keys()
    for method, matrix in result.confusion.items():
        np.testing.assert_array_equal(back.confusion[method], matrix)
    assert seed_stability(back.table) == seed_stability(result.table)
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "res" / "summary.csv"),
        result.summary(),
        check_dtype=False,  # CSV gives back int64 where summary() has float means of ints
    )


def test_load_results_errors(tmp_path: Path, result: EvaluationResult) -> None:
    with pytest.raises(InputError, match="not a folder"):
        load_results(tmp_path / "missing")
    folder = save_results(result, tmp_path / "res")
    manifest = json.loads((folder / "evaluation.json").read_text())

    def write(change: dict[str, object]) -> None:
        (folder / "evaluation.json").write_text(json.dumps({**manifest, **change}))

    write({"rows": manifest["rows"] + 1})
    with pytest.raises(InputError, match=r"results.csv: \d+ rows, but evaluation.json says"):
        load_results(folder)
    write({"version": 99})
    with pytest.raises(InputError, match="results version 99"):
        load_results(folder)
    write({"confusion": {"introspect": [[1, 2], [3, 4]]}})
    with pytest.raises(InputError, match=r"has shape \(2, 2\), expected \(9, 9\)"):
        load_results(folder)
    write({})
    table = pd.read_csv(folder / "results.csv")
    table.drop(columns=["accuracy"]).to_csv(folder / "results.csv", index=False)
    with pytest.raises(InputError, match=r"missing columns \['accuracy'\]"):
        load_results(folder)


# ---------------------------------------------------------------------------- in a browser

_CHECK = """<script>
window.__problems = [];
window.addEventListener("error", function (e) {
  var t = e.target;
  window.__problems.push(t && t.tagName ? "failed to load " + t.tagName : "error: " + e.message);
}, true);
document.addEventListener("securitypolicyviolation", function (e) {
  window.__problems.push("blocked by the page's policy: " + e.blockedURI);
});
(function () {
  var original = console.error;
  console.error = function () {
    window.__problems.push("console.error: " + Array.prototype.join.call(arguments, " "));
    original.apply(console, arguments);
  };
})();
window.addEventListener("load", function () {
  var images = Array.prototype.slice.call(document.images);
  var out = document.createElement("pre");
  out.id = "render-check";
  out.textContent = JSON.stringify({
    images: images.length,
    broken: images.filter(function (i) { return !i.complete || i.naturalWidth === 0; }).length,
    sections: document.querySelectorAll("section").length,
    scroll_width: document.documentElement.scrollWidth,
    problems: window.__problems
  });
  document.body.appendChild(out);
});
</script>"""


def _chromium(page: Path, profile: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
            f"--user-data-dir={profile}",
            "--window-size=1280,4000",
            *extra,
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def _render_check(page: str, folder: Path) -> dict[str, object]:
    """Load ``page`` with the checking script placed before the page's own policy."""
    probe = folder / "probe.html"
    probe.write_text(page.replace("<head>", "<head>" + _CHECK, 1), encoding="utf-8")
    done = _chromium(probe, folder / "profile", "--virtual-time-budget=10000", "--dump-dom")
    found = re.search(r'<pre id="render-check">(.*?)</pre>', done.stdout, re.S)
    assert found, f"chromium gave no render check; stderr: {done.stderr[-2000:]}"
    report: dict[str, object] = json.loads(found.group(1).replace("&quot;", '"'))
    console = [line for line in done.stderr.splitlines() if "CONSOLE" in line]
    report["console"] = console
    return report


needs_chromium = pytest.mark.skipif(
    shutil.which(CHROMIUM) is None and shutil.which("chromium") is None,
    reason="headless Chromium is not installed (Debian: apt-get install -y chromium)",
)


@needs_chromium
def test_report_renders_in_chromium(report_path: Path, tmp_path: Path) -> None:
    page = report_path.read_text(encoding="utf-8")
    check = _render_check(page, tmp_path)
    assert check["images"] == len(_pngs(page)) == 11
    assert check["broken"] == 0
    assert check["sections"] == len(SECTIONS)
    assert check["problems"] == []
    assert check["console"] == []
    assert isinstance(check["scroll_width"], int)
    assert check["scroll_width"] <= 1280

    shot = tmp_path / "shot.png"
    done = _chromium(report_path, tmp_path / "profile2", f"--screenshot={shot}")
    assert shot.exists(), done.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert pixels.shape == (4000, 1280)
    assert pixels.std() > 20, "the screenshot is (nearly) blank"
    # content all the way down: every 500-pixel band of the page holds something
    assert all(band.std() > 10 for band in np.array_split(pixels, 8))


@needs_chromium
def test_render_check_catches_a_broken_image(report_path: Path, tmp_path: Path) -> None:
    """The browser check is not vacuous: a corrupt image and an external one are reported."""
    page = report_path.read_text(encoding="utf-8")
    bad = page.replace(
        "</main>",
        '<img src="data:image/png;base64,AAAA" alt="corrupt">'
        '<img src="http://example.invalid/x.png" alt="external"></main>',
    )
    check = _render_check(bad, tmp_path)
    assert check["broken"] == 2
    problems = check["problems"]
    assert isinstance(problems, list)
    assert any("policy" in p for p in problems), problems
    assert any("failed to load IMG" in p for p in problems), problems
