"""The session and experiment reports, opened in a real headless Chromium: the headline
figures show summary.json's numbers, every embedded figure decodes to a non-blank image,
the screenshot shows them, and the session links resolve. The tables beside the experiment
page are checked against the sessions' own summary.json files; batch writes the page beside
its table; the demo ends with the report's path and its headline.
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from browser_pages import assert_figures_rendered, image_problem, inked, open_in_browser
from kerchief.cli import main
from kerchief.processing.process import process_session
from kerchief.twin.config import TwinCamera, TwinConfig
from kerchief.twin.run import record_twin_session


def pct(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{100 * x:.{digits}f} %"


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> list[Path]:
    """Three small processed twin sessions: two of accel (one long enough to settle), one throw."""
    root = tmp_path_factory.mktemp("reports")
    cfg = TwinConfig(camera=TwinCamera(width=160, height=120))
    out = []
    for name, strategy, duration_s, seed in (
        ("accel_long", "accel", 8.0, 1), ("accel_short", "accel", 3.0, 2), ("throw", "throw", 3.0, 3),
    ):  # fmt: skip
        path = root / "sessions" / name
        record_twin_session(path, strategy, duration_s=duration_s, seed=seed, config=cfg)
        process_session(path, seed=seed)
        out.append(path)
    return out


@pytest.fixture(scope="module")
def experiment(sessions, tmp_path_factory) -> Path:
    """``kerchief report`` over the sessions; the folder of its page and tables."""
    out = tmp_path_factory.mktemp("experiment") / "pages"
    assert main(["report", *map(str, sessions), "--out", str(out), "--json"]) == 0
    return out


def test_session_report_in_a_browser(sessions, requires_chromium, tmp_path):
    session = sessions[0]
    summary = json.loads((session / "derived" / "summary.json").read_text())
    page = session / "derived" / "report" / "report.html"
    probe, shot = open_in_browser(requires_chromium, page, tmp_path / "session.png")
    headline = probe["headline"]
    assert pct(summary["unfolding_steady_mean"]) in headline
    assert pct(summary["unfolding_cv"], 2) in headline
    t90 = summary["t90_s"]
    assert ("—" if t90 is None else f"{t90:.2f} s") in headline
    assert f"{summary['tracking_rmse_mm']:.2f} mm" in headline
    assert f"R² {summary['tracking_r2']:.4f}" in headline
    assert pct(summary["sim"]["unfolding_steady_mean"]) in headline
    assert f"{summary['frames_used']} / {summary['frames']}" in headline
    assert inked(shot, probe["headline_box"]) > 0.01  # the headline is on screen
    assert_figures_rendered(probe, shot, page.read_text(), expected=3)


def test_experiment_report_in_a_browser(sessions, experiment, requires_chromium, tmp_path):
    page = experiment / "experiment.html"
    probe, shot = open_in_browser(requires_chromium, page, tmp_path / "experiment.png")
    assert re.search(r"sessions\s+3\b", probe["headline"], re.I)
    assert_figures_rendered(probe, shot, page.read_text(), expected=3)
    linked = sorted(Path(href.removeprefix("file://")).resolve() for href in probe["links"])
    reports = sorted((s / "derived" / "report" / "report.html").resolve() for s in sessions)
    assert linked == reports  # relative links, resolved by the browser, reach each report


def test_a_broken_or_blank_image_is_caught(sessions, requires_chromium, tmp_path):
    """The check fails on an undecodable, a cut and a white image (it can fail)."""
    html = (sessions[0] / "derived" / "report" / "report.html").read_text()
    buf = io.BytesIO()
    Image.new("RGB", (400, 300), "white").save(buf, format="PNG")
    images = list(re.finditer(r"data:image/png;base64,([A-Za-z0-9+/=]+)", html))
    assert len(images) == 3
    replacements = [
        "bm90IGEgUE5H",
        images[1].group(1)[:200],
        base64.b64encode(buf.getvalue()).decode(),
    ]
    parts, end = [], 0
    for found, replacement in zip(images, replacements, strict=True):
        parts += [html[end : found.start(1)], replacement]
        end = found.end(1)
    broken = tmp_path / "broken.html"
    broken.write_text("".join(parts) + html[end:])
    probe, shot = open_in_browser(requires_chromium, broken, tmp_path / "broken.png")
    problems = [image_problem(img, shot) for img in probe["images"]]
    assert all(problems), problems
    assert "not decoded" in problems[0] and "blank" in problems[2]


def test_experiment_tables_match_the_sessions(sessions, experiment):
    pages = experiment
    summaries = [json.loads((s / "derived" / "summary.json").read_text()) for s in sessions]
    groups = pd.read_csv(pages / "experiment_groups.csv").set_index("group")
    assert groups.equals(pd.read_parquet(pages / "experiment_groups.parquet").set_index("group"))
    assert list(groups.index) == ["accel", "throw"] and list(groups["n"]) == [2, 1]
    accel = [s["unfolding_steady_mean"] for s in summaries[:2]]
    accel = [x for x in accel if x is not None]
    if accel:
        assert groups.loc["accel", "unfolding_steady_mean_mean"] == pytest.approx(np.mean(accel))
    rmse = [s["tracking_rmse_mm"] for s in summaries[:2]]
    assert groups.loc["accel", "tracking_rmse_mm_mean"] == pytest.approx(np.mean(rmse))
    assert groups.loc["accel", "tracking_rmse_mm_sd"] == pytest.approx(np.std(rmse, ddof=1))
    successes = sum(x >= 0.9 for x in accel)
    assert groups.loc["accel", "successes"] == successes
    per_session = pd.read_csv(pages / "experiment_sessions.csv")
    assert list(per_session["session"]) == [str(s) for s in sessions]


def test_report_groups_by_a_field_and_refuses_bad_input(sessions, tmp_path, capsys):
    out = tmp_path / "by_seed"
    assert main(["report", *map(str, sessions), "--out", str(out), "--group-by", "extra.seed"]) == 0
    groups = pd.read_csv(out / "experiment_groups.csv")
    assert sorted(groups["group"]) == [1, 2, 3]
    unprocessed = tmp_path / "raw"
    unprocessed.mkdir()
    (unprocessed / "session.json").write_text((sessions[0] / "session.json").read_text())
    capsys.readouterr()
    assert main(["report", str(unprocessed), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"kerchief process {unprocessed}" in err
    assert main(["report", str(sessions[0]), "--out", str(out), "--group-by", "no.such"]) == 2
    assert "no.such" in capsys.readouterr().err


def test_batch_writes_the_experiment_page_beside_its_table(sessions, tmp_path, capsys):
    copies = [shutil.copytree(s, tmp_path / "in" / s.name) for s in sessions[1:]]
    stem = tmp_path / "out" / "summary"
    args = ["batch", *map(str, copies), "--table", str(stem), "--quiet", "--json"]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["report"]["html"] == str(stem.with_suffix(".html"))
    html = stem.with_suffix(".html").read_text()
    for copy in copies:  # each session linked, relative to the page
        assert f'href="../in/{copy.name}/derived/report/report.html"' in html
    groups = pd.read_csv(tmp_path / "out" / "summary_groups.csv")
    assert list(groups["group"]) == ["accel", "throw"] and list(groups["n"]) == [1, 1]


def test_demo_ends_with_the_report_path_and_the_headline(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--duration-s", "2", "--quiet"]) == 0
    *_, report_line, headline_line = capsys.readouterr().out.strip().splitlines()
    summary = json.loads((tmp_path / "session" / "derived" / "summary.json").read_text())
    assert report_line == f"report: {summary['report']}" and Path(summary["report"]).is_file()
    assert headline_line.startswith("headline: unfolding ")
    assert f"tracking RMSE {summary['tracking_rmse_mm']:.2f} mm" in headline_line
    assert f"frames {summary['frames_used']}/{summary['frames']} used" in headline_line
