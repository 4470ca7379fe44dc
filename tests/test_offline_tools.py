"""``biomow embed`` and ``biomow evaluate`` on folders the test generates from the lawn simulator."""

from __future__ import annotations

import csv
import signal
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
    first = biomow("embed", str(lawn_folders / "frames"), "--out", str(out), "--cache", str(tmp_path / "cache"))
    assert first.returncode == 0, first.stderr
    result = EmbeddedSet.load(out)
    assert result.vectors.shape == (60, 1280) and result.backbone == "efficientnet-lite0"
    assert set(result.datasets) == {"frames"}
    assert list((tmp_path / "cache" / result.weights_hash).glob("*.npz"))
    again = biomow("embed", str(lawn_folders / "frames"), "--out", str(tmp_path / "again"), "--cache", str(tmp_path / "cache"))
    assert again.returncode == 0
    np.testing.assert_array_equal(EmbeddedSet.load(tmp_path / "again.npz").vectors, result.vectors)
    assert f"wrote {tmp_path / 'again.npz'}" in again.stdout  # the file written, suffix and all
    for run in (first, again):  # the cached run too
        assert f"biomow embed: skipped 1 unreadable file(s), e.g. {lawn_folders / 'frames' / '9999_broken.jpg'}" in run.stderr


@pytest.mark.parametrize("tool", ["embed", "evaluate"])
def test_an_out_file_that_is_a_folder_is_refused_before_any_work(lawn_folders, tmp_path, tool):
    args = {"embed": [str(lawn_folders / "patrol")],
            "evaluate": ["--patrol", str(lawn_folders / "patrol"), "--frames", str(lawn_folders / "frames")]}[tool]
    run = biomow(tool, *args, "--out", str(tmp_path))
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert f"biomow {tool}: --out {tmp_path} is a folder; give a file name" in run.stderr
    assert "embedding" not in run.stderr  # refused before the network was loaded


#: ``biomow`` with SIGINT as a terminal gives it: a background job or a test runner may pass it on
#: ignored or blocked, and Python then never raises KeyboardInterrupt.
AS_AT_A_TERMINAL = (
    "import runpy, signal, sys; signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
    "signal.signal(signal.SIGINT, signal.default_int_handler); sys.argv = ['biomow', *sys.argv[1:]]; "
    "runpy.run_module('services.cli', run_name='__main__')"
)


def test_embed_stopped_with_ctrl_c_says_so_and_the_next_run_goes_on(lawn_folders, tmp_path):
    cache = tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, "-c", AS_AT_A_TERMINAL, "embed", str(lawn_folders / "patrol"), str(lawn_folders / "frames"),
                             "--out", str(tmp_path / "all.npz"), "--cache", str(cache)],
                            cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        started = proc.stderr.readline()  # stderr is no terminal: one line instead of a bar, once embedding starts
        assert started.startswith("embedding with efficientnet-lite0: 121 images"), started
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "biomow embed: interrupted; what was embedded is cached: run the same command again to go on" in err
    assert "Traceback" not in err and not (tmp_path / "all.npz").exists()
    again = biomow("embed", str(lawn_folders / "patrol"), str(lawn_folders / "frames"), "--out", str(tmp_path / "all.npz"), "--cache", str(cache))
    assert again.returncode == 0, again.stderr
    assert EmbeddedSet.load(tmp_path / "all.npz").vectors.shape == (120, 1280)
    assert not list(cache.rglob("*.partial.npz"))


def test_an_interrupted_embedding_resumes_where_it_stopped(lawn_folders, tmp_path):
    """Ctrl-C arrives as KeyboardInterrupt wherever Python is; here in the progress callback after two batches."""
    from shared.backbones import EfficientNetLite0Settings, load_backbone
    from shared.offline import embed_inputs

    backbone = load_backbone(EfficientNetLite0Settings(warmup=False))
    seen = []

    def stop_after_two_batches(n: int) -> None:
        seen.append(n)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        embed_inputs([lawn_folders / "patrol"], backbone, cache=tmp_path, progress=stop_after_two_batches)
    (partial,) = tmp_path.rglob("*.partial.npz")
    assert len(EmbeddedSet.load(partial).items) == 32
    resumed = []
    result = embed_inputs([lawn_folders / "patrol"], backbone, cache=tmp_path, progress=resumed.append)
    assert resumed[0] == 32 and sum(resumed) == 60  # the first 32 from the partial file, the rest embedded
    fresh = embed_inputs([lawn_folders / "patrol"], backbone, cache=None)
    assert result.items == fresh.items
    np.testing.assert_allclose(result.vectors, fresh.vectors, atol=1e-5)
    assert not partial.exists()


def test_embed_missing_input_is_a_clear_error(tmp_path):
    run = biomow("embed", str(tmp_path / "nope"), "--out", str(tmp_path / "x.npz"))
    assert run.returncode == 2 and "not found" in run.stderr and "Traceback" not in run.stderr


def test_evaluate_spares_the_flowery_frames(lawn_folders, tmp_path):
    out = tmp_path / "eval.csv"
    run = biomow("evaluate", "--patrol", str(lawn_folders / "patrol"), "--frames", str(lawn_folders / "frames"),
                 "--out", str(out), "--cache", str(tmp_path / "cache"), "--set", "density.tau.share=0.25")
    assert run.returncode == 0, run.stderr
    assert "60 frames" in run.stdout and "spare" in run.stdout
    assert "(spare-share, aiming at 25 %, k=10, l2;" in run.stdout  # a partial --set keeps the default rule
    assert f"wrote {out}, {out.with_suffix('.png')}" in run.stdout
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 60 and set(rows[0]) == {"path", "density", "tau", "action", "mode", "map_action", "map_spared_cells",
                                                "map_spared_share", "map_tau", "map_min_rho"}
    assert {r["mode"] for r in rows} == {"frozen"} and "mode=frozen" in run.stdout
    share = lambda r: int(r["path"].rsplit("_", 1)[1][:3])  # noqa: E731
    spared = [share(r) for r in rows if r["action"] == "spare"]
    mown = [share(r) for r in rows if r["action"] == "mow"]
    assert spared and mown
    assert np.mean(spared) > np.mean(mown) + 10  # spared frames hold clearly more plants
    sheet = cv2.imread(str(out.with_suffix(".png")))
    assert sheet is not None and sheet.shape[1] > 600
    from bench.docs_samples import SAMPLES, block_of, skeleton

    page = skeleton(block_of("docs/analysis.md", "analysis-evaluate"))  # bench/docs_samples.py wrote it from a real run
    assert page == skeleton(SAMPLES["analysis-evaluate"].select(run.stdout.splitlines())), "run python bench/docs_samples.py analysis-evaluate"
