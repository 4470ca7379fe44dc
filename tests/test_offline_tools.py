"""``biomow embed`` and ``biomow evaluate`` on folders the test generates from the lawn simulator."""

from __future__ import annotations

import csv
import subprocess
import sys

import cv2
import numpy as np
import pytest

from shared.lawn import Lawn, LawnSettings, Robot, RobotSettings, ViewSettings, render_view, view_truth
from shared.offline import EmbeddedSet
from tests.harness import REPO


@pytest.fixture(scope="module")
def lawn_folders(tmp_path_factory):
    """patrol/ and frames/ of simulated camera views; file names carry the true plant share."""
    root = tmp_path_factory.mktemp("lawn")
    lawn = Lawn.generate(LawnSettings(seed=1, resolution=200))
    robot = Robot(RobotSettings(seed=1), lawn.width_m, lawn.height_m)
    for name in ("patrol", "frames"):
        (root / name).mkdir()
    for i in range(120):
        pose = robot.step(0.5)
        share = view_truth(lawn, pose, ViewSettings())
        folder = "patrol" if i < 60 else "frames"
        cv2.imwrite(str(root / folder / f"{i:04d}_{int(share * 100):03d}.jpg"), render_view(lawn, pose))
    (root / "frames" / "9999_broken.jpg").write_bytes(b"not an image")
    return root


def biomow(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_embed_writes_npz_and_caches(lawn_folders, tmp_path):
    out = tmp_path / "lawn.npz"
    first = biomow("embed", str(lawn_folders / "patrol"), "--out", str(out), "--cache", str(tmp_path / "cache"))
    assert first.returncode == 0, first.stderr
    result = EmbeddedSet.load(out)
    assert result.vectors.shape == (60, 1280) and result.backbone == "efficientnet-lite0"
    assert set(result.datasets) == {"patrol"}
    assert list((tmp_path / "cache" / result.weights_hash).glob("*.npz"))
    again = biomow("embed", str(lawn_folders / "patrol"), "--out", str(tmp_path / "again.npz"), "--cache", str(tmp_path / "cache"))
    np.testing.assert_array_equal(EmbeddedSet.load(tmp_path / "again.npz").vectors, result.vectors)
    assert again.returncode == 0


def test_embed_missing_input_is_a_clear_error(tmp_path):
    run = biomow("embed", str(tmp_path / "nope"), "--out", str(tmp_path / "x.npz"))
    assert run.returncode == 2 and "not found" in run.stderr and "Traceback" not in run.stderr


def test_evaluate_spares_the_flowery_frames(lawn_folders, tmp_path):
    out = tmp_path / "eval.csv"
    run = biomow("evaluate", "--patrol", str(lawn_folders / "patrol"), "--frames", str(lawn_folders / "frames"),
                 "--out", str(out), "--cache", str(tmp_path / "cache"),
                 "--set", "density.tau.rule=spare-share", "--set", "density.tau.share=0.2")
    assert run.returncode == 0, run.stderr
    assert "60 frames" in run.stdout and "spare" in run.stdout
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 60 and set(rows[0]) == {"path", "density", "tau", "action", "mode"}
    assert {r["mode"] for r in rows} == {"frozen"} and "mode=frozen" in run.stdout
    share = lambda r: int(r["path"].rsplit("_", 1)[1][:3])  # noqa: E731
    spared = [share(r) for r in rows if r["action"] == "spare"]
    mown = [share(r) for r in rows if r["action"] == "mow"]
    assert spared and mown
    assert np.mean(spared) > np.mean(mown) + 10  # spared frames hold clearly more plants
    sheet = cv2.imread(str(out.with_suffix(".png")))
    assert sheet is not None and sheet.shape[1] > 600
