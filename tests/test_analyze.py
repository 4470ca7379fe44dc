"""``biomow analyze`` on generated folders: near-duplicate vs varied lawns, tables, figures, errors."""

from __future__ import annotations

import csv
import subprocess
import sys

import cv2
import numpy as np
import pytest

from services.tools.analyze.report import ScoresError, read_scores
from services.tools.analyze.stats import DatasetStats, TooFewFrames, dataset_stats, spearman
from shared.lawn import Lawn, LawnSettings, Robot, RobotSettings, render_view
from tests.harness import REPO

N = 30


def biomow(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """same/ (one lawn view + tiny noise), lawn/ (views along a drive), colours/ (random blobs)."""
    root = tmp_path_factory.mktemp("datasets")
    for name in ("same", "lawn", "colours", "tiny"):
        (root / name).mkdir()
    lawn = Lawn.generate(LawnSettings(seed=3, resolution=200))
    robot = Robot(RobotSettings(seed=3), lawn.width_m, lawn.height_m)
    base = render_view(lawn, robot.step(0.5))
    rng = np.random.default_rng(0)
    for i in range(N):
        noisy = np.clip(base.astype(np.int16) + rng.integers(-2, 3, base.shape), 0, 255).astype(np.uint8)
        cv2.imwrite(str(root / "same" / f"{i:03d}.png"), noisy)
        for _ in range(4):
            pose = robot.step(0.5)
        cv2.imwrite(str(root / "lawn" / f"{i:03d}.png"), render_view(lawn, pose))
        img = np.full((240, 320, 3), rng.integers(0, 256, 3), np.uint8)
        for _ in range(6):
            centre = tuple(int(v) for v in rng.integers(0, 320, 2))
            cv2.circle(img, centre, int(rng.integers(10, 80)), [int(c) for c in rng.integers(0, 256, 3)], -1)
        cv2.imwrite(str(root / "colours" / f"{i:03d}.png"), img)
    for i in range(5):
        cv2.imwrite(str(root / "tiny" / f"{i:03d}.png"), base)
    (root / "scores.csv").write_text("dataset,score\nsame,1\nlawn,3\ncolours,5\nunused,2\n")
    return root


@pytest.fixture(scope="module")
def analysis(folders, tmp_path_factory):
    """One run over the three datasets with scores; most tests read what it printed and wrote."""
    out = tmp_path_factory.mktemp("out")
    run = biomow("analyze", *(str(folders / d) for d in ("same", "lawn", "colours")), "--out", str(out),
                 "--k", "5", "--scores", str(folders / "scores.csv"), "--cache", str(folders / "cache"))
    assert run.returncode == 0, run.stderr
    return run, out


def test_the_analysis_pages_sample_has_the_shape_of_its_output(analysis):
    """docs/analysis.md's sample (bench/docs_samples.py) prints the lines and fields this run prints: table, ρ_s, backbone."""
    from bench.docs_samples import block_of, skeleton

    assert skeleton(block_of("docs/analysis.md", "analysis-analyze")) == skeleton(analysis[0].stdout.splitlines()), \
        "run python bench/docs_samples.py analysis-analyze"


def test_sigma_d_orders_near_duplicates_below_varied_frames(analysis):
    _, out = analysis
    rows = {r["dataset"]: r for r in csv.DictReader((out / "analysis.csv").open())}
    sigma = {d: float(r["sigma_d"]) for d, r in rows.items()}
    assert sigma["same"] < sigma["lawn"] and sigma["same"] < sigma["colours"]
    assert sigma["same"] < 0.5 * min(sigma["lawn"], sigma["colours"])
    density = {d: float(r["mean_density"]) for d, r in rows.items()}
    assert density["same"] > density["lawn"]  # near-duplicates are crowded


def test_csv_and_markdown_tables_have_one_row_per_dataset(analysis):
    run, out = analysis
    rows = list(csv.DictReader((out / "analysis.csv").open()))
    assert [r["dataset"] for r in rows] == ["same", "lawn", "colours"]
    assert all(r["frames"] == str(N) and r["k"] == "5" for r in rows)
    assert [r["score"] for r in rows] == ["1", "3", "5"]
    md = (out / "analysis.md").read_text()
    assert md.startswith("| dataset | frames | σ_D | mean kNN density (k=5) | expert score |")
    assert all(f"| {d} | {N} |" in md for d in ("same", "lawn", "colours"))
    assert "efficientnet-lite0@" in md
    for d in ("same", "lawn", "colours"):
        assert d in run.stdout


def test_scores_give_a_spearman_correlation(analysis):
    run, out = analysis
    line = next(x for x in run.stdout.splitlines() if x.startswith("Spearman"))
    rho = float(line.split("ρ_s = ")[1].split()[0])
    assert -1 <= rho <= 1
    assert rho > 0  # near-duplicates got the lowest score and have the lowest σ_D
    assert "Spearman correlation of σ_D" in (out / "analysis.md").read_text()


@pytest.mark.parametrize("name", ["embedding-map.png", "densities.png"])
def test_figures_are_valid_images_of_sensible_size(analysis, name):
    _, out = analysis
    img = cv2.imread(str(out / name))
    assert img is not None and min(img.shape[:2]) > 300
    assert img.std() > 5  # not a blank canvas


def test_too_few_frames_for_k_is_a_clear_error(folders, tmp_path):
    run = biomow("analyze", str(folders / "same"), str(folders / "tiny"), "--out", str(tmp_path), "--k", "10")
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "'tiny'" in run.stderr and "at least 11" in run.stderr and "--k" in run.stderr
    assert not (tmp_path / "analysis.csv").exists()


def test_mixed_backbones_in_the_cache_are_refused(folders, analysis, tmp_path):
    cache = folders / "cache"
    (hash_dir,) = [p for p in cache.iterdir() if p.is_dir()]
    foreign = hash_dir / "foreign.npz"
    np.savez(foreign, vectors=np.zeros((2, 4), np.float32), items=np.array(["a", "b"]), datasets=np.array(["x", "x"]),
             backbone="plantnet-resnet50", weights_hash="0123abcd", dim=4)
    try:
        run = biomow("analyze", str(folders / "lawn"), "--out", str(tmp_path), "--k", "5", "--cache", str(cache))
    finally:
        foreign.unlink()
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "mixes backbones" in run.stderr and "foreign.npz" in run.stderr and "--no-cache" in run.stderr


# ---- the pure core and the scores file, without a network


def test_dataset_stats_refuses_fewer_than_k_plus_one():
    with pytest.raises(TooFewFrames, match="at least 11"):
        dataset_stats("d", np.zeros((10, 8), np.float32), k=10)


def test_spearman_of_perfectly_ordered_datasets_is_one():
    rng = np.random.default_rng(0)
    stats = [dataset_stats(str(s), (s * rng.standard_normal((20, 8))).astype(np.float32), 5) for s in (1, 2, 4)]
    from dataclasses import replace

    stats = [replace(s, score=float(i + 1)) for i, s in enumerate(stats)]
    rho, p = spearman(stats)
    assert rho == pytest.approx(1.0) and 0 <= p <= 1


def test_spearman_of_the_papers_table_i():
    """Paper Table I: σ_D of D1–D6 against the expert's scores."""
    table = [(10.33, 4), (11.42, 5), (12.56, 5), (8.70, 1), (9.13, 2), (9.51, 2)]
    stats = [DatasetStats(f"D{i}", 100, sd, 1.0, np.ones(100), float(sc)) for i, (sd, sc) in enumerate(table, 1)]
    rho, p = spearman(stats)
    assert rho == pytest.approx(0.971, abs=1e-3)
    assert p == pytest.approx(8 / 720)  # 8 of the 6! pairings correlate at least as strongly, either way


def test_scores_file_missing_a_dataset_names_it(tmp_path):
    f = tmp_path / "s.csv"
    f.write_text("dataset,score\nlawn,3\n")
    with pytest.raises(ScoresError, match="no score for 'meadow'"):
        read_scores(f, ["lawn", "meadow"])


@pytest.mark.parametrize("text", ["dataset,score\nlawn,7\n", "dataset,score\nlawn,high\n", "name,value\nlawn,3\n"],
                         ids=["out-of-range", "not-a-number", "wrong-columns"])
def test_scores_file_bad_rows_are_refused(tmp_path, text):
    f = tmp_path / "s.csv"
    f.write_text(text)
    with pytest.raises(ScoresError):
        read_scores(f, ["lawn"])


def test_missing_score_via_cli_exits_2_before_embedding(folders, tmp_path):
    run = biomow("analyze", str(folders / "same"), str(folders / "tiny"), "--out", str(tmp_path), "--k", "3",
                 "--scores", str(folders / "scores.csv"))
    assert run.returncode == 2 and "no score for 'tiny'" in run.stderr and "Traceback" not in run.stderr


def test_the_printed_tables_decimal_points_line_up():
    stats = [DatasetStats("a", 80, 3.862, 0.2913, np.ones(2)), DatasetStats("bb", 80, 12.56, 0.01634, np.ones(2))]
    from services.tools.analyze.report import text_table

    rows = text_table(stats, 10).splitlines()[2:]
    points = [[i for i, c in enumerate(r) if c == "."] for r in rows]  # σ_D's, then the mean density's
    assert points[0] == points[1] and len(points[0]) == 2, rows
    assert "3.86 " in rows[0] and "12.56 " in rows[1] and rows[1].endswith("0.0163")  # 4 digits on the largest


def test_pca_reports_the_variance_its_axes_explain():
    from services.tools.analyze.plots import pca_2d

    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 5)) * np.array([5.0, 2.0, 1.0, 0.5, 0.1])
    xy, (v1, v2) = pca_2d(x.astype(np.float32))
    assert xy.shape == (200, 2) and v1 > v2 > 0 and v1 + v2 <= 1
    assert v1 == pytest.approx(25 / 30.26, abs=0.05)
