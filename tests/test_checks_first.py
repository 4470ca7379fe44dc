"""Checks before anything opens (issue 35.4): a path, device, key or value that cannot work ends a
service or tool with exit code 2 and one line, before a router is awaited, torch imported or a
photo embedded; and each service's ``--help`` example is one its settings take."""

from __future__ import annotations

import re
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tests.harness import REPO

#: a process that waits for a router or embeds photos would run into this, not exit at once.
LIMIT_S = 60


def biomow(*args: str, code: str | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", code, *args] if code else [sys.executable, "-m", "services.cli", *args]
    return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=LIMIT_S)


def refused(run: subprocess.CompletedProcess) -> str:
    """The one line a refused command printed; fails unless it exited 2 with one line and nothing on stdout."""
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2 and len(lines) == 1 and not run.stdout, (run.returncode, run.stdout, run.stderr)
    return lines[0]


@pytest.fixture
def photos(tmp_path):
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(str(folder / f"{i:02d}.jpg"), rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    return folder


@pytest.mark.parametrize("extra, expected", [
    (("--config", "configs/camera-folder.toml", "--set", "source.path=/my/photos"),
     "biomow camera: source.path: camera folder /my/photos does not exist"),
    (("--set", "source.type=video", "--set", "source.path=/my/lawn.mp4"), "biomow camera: source.path: camera video /my/lawn.mp4 does not exist"),
], ids=["folder", "video"])
def test_the_camera_refuses_a_missing_source_before_awaiting_a_router(extra, expected):
    line = refused(biomow("camera", "--set", "bus.connect=[\"tcp/127.0.0.1:9\"]", *extra))
    assert line.startswith(expected) and "--set source.path=" in line


def test_the_camera_refuses_a_folder_without_images(tmp_path):
    assert "holds no images" in refused(biomow("camera", "--set", "source.type=folder", "--set", f"source.path={tmp_path}"))


def test_the_actuator_refuses_a_gpio_chip_that_is_not_there():
    line = refused(biomow("actuator", "--set", "relay.type=gpiod", "--set", "relay.line=17", "--set", "relay.chip=/dev/no-gpiochip"))
    assert line.startswith("biomow actuator: relay.chip: GPIO chip /dev/no-gpiochip does not exist")


@pytest.mark.parametrize("service, key", [("recorder", "directory"), ("density", "state_dir")])
def test_a_folder_that_cannot_be_written_is_refused_before_awaiting_a_router(tmp_path, service, key):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    line = refused(biomow(service, "--set", "bus.connect=[\"tcp/127.0.0.1:9\"]", "--set", f"{key}={blocker / 'below'}"))
    assert line.startswith(f"biomow {service}: {key}: {blocker / 'below'} is not a writable folder") and f"--set {key}=" in line


def test_the_router_refuses_credentials_that_are_not_there(tmp_path):
    line = refused(biomow("router", "--credentials", str(tmp_path / "none")))
    assert line == f"biomow router: credentials: {tmp_path / 'none'} holds no identities.json; create it with `biomow certs init {tmp_path / 'none'}`"


def test_the_embedder_refuses_a_weights_file_that_is_not_there(tmp_path):
    line = refused(biomow("embedder", "--set", "backbone.type=plantnet-resnet50", "--set", f"backbone.weights={tmp_path / 'none.tar'}"))
    assert line.startswith("biomow embedder: backbone.weights: ") and "does not exist" in line


def test_evaluate_refuses_a_k_its_patrol_cannot_hold_before_embedding(photos, tmp_path):
    """Four patrol photos cannot calibrate k = 30: said at once, no photo embedded (no cache written), no torch."""
    cache = tmp_path / "cache"
    code = ("import sys; from services.tools.evaluate.__main__ import cli; rc = cli(sys.argv[1:]); "
            "print('torch' in sys.modules, file=sys.stderr); sys.exit(rc)")
    run = biomow("--patrol", str(photos), "--frames", str(photos), "--out", str(tmp_path / "o.csv"), "--cache", str(cache),
                 "--set", "density.k=30", code=code)
    line, torch_loaded = run.stderr.strip().splitlines()
    assert run.returncode == 2 and torch_loaded == "False", run.stderr
    assert line == (f"biomow evaluate: density.k = 30 needs at least k+1 = 31 patrol images, {photos} holds 4: give a longer "
                    "patrol or a lower k (--set density.k=3)")
    assert not cache.exists()


def test_embed_says_what_the_paper_backbone_needs(photos, tmp_path):
    """Its own --help example without the weights names the file to give, not only 'Field required'."""
    run = biomow("embed", str(photos), "--out", str(tmp_path / "e.npz"), "--set", "backbone.type=plantnet-resnet50")
    assert run.returncode == 2
    assert "backbone.weights: Field required — the path of resnet50_weights_best_acc.tar" in run.stderr
    assert "--set backbone.weights=" in run.stderr
    missing = biomow("embed", str(photos), "--out", str(tmp_path / "e.npz"), "--set", "backbone.type=plantnet-resnet50",
                     "--set", f"backbone.weights={tmp_path / 'none.tar'}")
    assert refused(missing).startswith(f"biomow embed: backbone.weights: {tmp_path / 'none.tar'} does not exist")


def test_embed_run_again_reads_the_cache_without_loading_a_network(photos, tmp_path):
    cache = tmp_path / "cache"
    args = [str(photos), "--cache", str(cache), "--no-progress"]
    first = biomow("embed", *args, "--out", str(tmp_path / "first.npz"))
    assert first.returncode == 0, first.stderr
    code = ("import sys; from services.tools.embed.__main__ import cli; rc = cli(sys.argv[1:]); "
            "print('torch' in sys.modules, 'onnxruntime' in sys.modules); sys.exit(rc)")
    again = biomow(*args, "--out", str(tmp_path / "again.npz"), code=code)
    assert again.returncode == 0, again.stderr
    assert again.stdout.splitlines()[-1] == "False False"
    a, b = np.load(tmp_path / "first.npz"), np.load(tmp_path / "again.npz")
    assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)


SERVICES = {
    "camera": "services.camera.settings:CameraSettings",
    "density": "services.density.settings:DensityServiceSettings",
    "embedder": "services.embedder.settings:EmbedderSettings",
    "actuator": "services.actuator.settings:ActuatorSettings",
    "recorder": "services.recorder.settings:RecorderSettings",
    "router": "services.router.__main__:RouterSettings",
}


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_each_services_help_example_is_its_own_settings(service, capsys):
    """``--set fps=10 --set source.type=folder`` was every service's example; only the camera takes it."""
    import importlib

    from shared.config import load_settings, set_overrides

    module = importlib.import_module(f"services.{service}.__main__")
    with pytest.raises(SystemExit):
        module.cli(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    example = re.search(r"override one setting, e\.g\. (.*?) \(repeatable\)", text)[1]
    pairs = re.findall(r"--set (\S+)", example)
    assert pairs and (service == "camera" or "source.type=folder" not in pairs)
    module_name, model = SERVICES[service].split(":")
    load_settings(getattr(importlib.import_module(module_name), model), overrides=set_overrides(pairs))
