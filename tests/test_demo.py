"""``biomow demo``: its parts on their own, then a short run end to end (real processes, real weights)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict

import cv2
import pytest

from services.tools.demo.options import DemoOptions, parse_options
from services.tools.demo.plan import service_overrides
from services.tools.demo.report import DemoMetrics, LawnReport, summary, warnings
from services.tools.demo.run import Observed, last_error
from services.tools.demo.watch import DecisionCounts
from shared.lawn import LawnMetrics
from shared.details import RarityStats
from shared.messages import DensityStats, Heartbeat
from tests.harness import REPO

LAWN = LawnMetrics(
    plant_preserved=0.9, grass_mown=0.5, coverage=0.6, path_length_m=12.4, plant_preserved_visited=0.8,
    grass_mown_visited=0.7, plant_cells=100, grass_cells=900, plant_lost_cells=10, grass_mown_cells=450,
    visited_cells=600, plant_area_m2=0.25, preserved_by_kind={"daisy": 0.9},
)


def _beat(service: str, dropped: int = 0, latency_ms: dict[str, float] | None = None) -> Heartbeat:
    return Heartbeat(service=service, robot_id="mower", time_ns=1, uptime_s=1.0, state="running",
                     counters={"dropped": dropped}, queue_depth=0, latency_ms=latency_ms or {})


def _density(**changes) -> DensityStats:
    return DensityStats(**{**dict(stage="mow", n=30, dim=1280, tau=0.0847, sigma_d=7.9753, sigma_d_patrol=8.2461, patrol_bank=20,
                                  k=10, metric="l2", tau_rule="spare-share", tau_share=0.2, policy="replace-oldest", index="flat",
                                  quarantined=0, patrol=3, mown=2, spared=1), **changes})


def test_command_line_defaults_are_the_run_settings_defaults():
    assert parse_options([]) == DemoOptions()
    options = parse_options(["--patrol", "30", "--mow", "60", "--tau-rule", "patrol-mean"])
    assert options.frames == 90 and options.tau_rule == "patrol-mean"


def test_plan_writes_the_camera_settings_and_sets_tau_per_rule(tmp_path):
    options = DemoOptions(out=tmp_path, patrol=30, mow=60, fps=5.0)
    overrides = service_overrides(options)
    camera = json.loads((tmp_path / "camera.json").read_text())
    assert camera["max_frames"] == 90 and camera["fps"] == 5.0 and camera["source"]["type"] == "sim"
    assert overrides["camera"] == ["--config", str(tmp_path.resolve() / "camera.json")]
    assert 'density.tau={"rule": "spare-share", "share": 0.2}' in overrides["density"]
    mean = service_overrides(options.model_copy(update={"tau_rule": "patrol-mean"}))
    assert 'density.tau={"rule": "patrol-mean"}' in mean["density"]
    # the lock-step drive cuts each 3 cm stretch with the blade's answer to its pose: the actuator must answer each one
    spots = next(a.split("=", 1)[1] for a in overrides["actuator"] if a.startswith("spots="))
    assert json.loads(spots)["answer_poses"] is True


def test_the_real_camera_reaches_the_camera_settings_seeded_by_the_demo(tmp_path):
    from services.camera.sources.sim import SimSource
    from shared.lawn import SimSourceSettings, camera_model

    options = parse_options(["--out", str(tmp_path), "--camera", "real", "--seed", "3"])
    overrides = service_overrides(options)
    source = SimSourceSettings.model_validate(json.loads((tmp_path / "camera.json").read_text())["source"])
    optics = source.sim.view.optics
    assert optics.preset == "real" and optics.projection == "perspective" and optics.seed == 3
    assert camera_model(source.sim.view).type == "homography"  # what the sim source publishes on camera/model
    assert SimSource(source).settings.sim.view == source.sim.view
    assert any(a.startswith("places.view_ahead_m=0.42") for a in overrides["density"])  # the view's middle, 0.29-0.55 m
    (tmp_path / "easy").mkdir()
    easy = service_overrides(DemoOptions(out=tmp_path / "easy", camera="easy"))
    assert json.loads((tmp_path / "easy" / "camera.json").read_text())["source"]["sim"]["view"]["optics"]["preset"] == "easy"
    assert not any(a.startswith("places.") for a in easy["density"])


def test_metrics_json_keeps_lawn_json_whole_and_prints_the_summary(tmp_path):
    lawn_doc = {**asdict(LAWN), "frames": 6, "late_blade_answers": 1}  # as the camera's sim source writes it
    (tmp_path / "lawn.json").write_text(json.dumps(lawn_doc))
    seen = Observed(decisions=DecisionCounts(patrol=3, mow=2, spare=1), density=_density(),
                    beats={"actuator": _beat("actuator", latency_ms={"p50": 20.0, "p90": 30.0, "p99": 40.0}),
                           "camera": _beat("camera", dropped=2)})
    metrics = DemoMetrics.of(LawnReport.read(tmp_path / "lawn.json"), seen, wall_time_s=12.3)
    metrics.write(tmp_path / "metrics.json")
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["lawn"] == lawn_doc
    assert written["decisions"] == {"patrol": 3, "mow": 2, "spare": 1}
    assert written["frames_dropped"] == {"actuator": 0, "camera": 2}
    assert (written["sigma_d_patrol"], written["sigma_d_end"], written["patrol_bank"], written["bank_end"]) == (8.2461, 7.9753, 20, 30)
    assert (written["tau_rule"], written["frames"], written["late_blade_answers"]) == ("spare-share", 6, 1)
    assert (written["plant_area_preserved"], written["plant_area_preserved_visited"], written["spared_share"]) == (0.9, 0.8, 1 / 3)
    text = summary(metrics, tmp_path)
    assert "plants preserved 90.0 % (80.0 % of those driven over), grass mown 50.0 % (coverage 60.0 %, 12 m driven)" in text
    assert "patrol σ_D = 8.246 (bank of 20 when the patrol ended; 7.975 at the end, 30 points), τ = 0.0847" in text
    assert "(spare-share, aiming at 20.0 % of the patrol's views, k = 10, l2)" in text
    assert "2 mow, 1 spare (33.3 % of the mowing frames spared)" in text
    assert written["frame_decisions"] == {"patrol": 3, "mow": 2, "spare": 1}  # the density's own counts
    assert "latency p50 20.0 ms, p99 40.0 ms" in text


def test_with_spots_the_spare_share_is_said_beside_the_frame_rules_in_the_unit_of_its_aim(tmp_path):
    """50 % of the frames hold spots while τ aims at 20 % of the patrol's views: the frame rule's own share says the aim was met."""
    rarity = RarityStats(tau=0.04, tau_rule="grass-deviation", memory=3999, judged=300, spotted=151, spared_cell_share=0.129)
    seen = Observed(decisions=DecisionCounts(patrol=150, mow=149, spare=151), beats={},
                    density=_density(patrol=150, mown=248, spared=52, rarity=rarity))
    text = summary(DemoMetrics.of(LawnReport(**asdict(LAWN), frames=450), seen, wall_time_s=1.0), tmp_path)
    assert "aiming at 20.0 % of the patrol's views" in text
    assert "149 mow, 151 spare (50.3 % of the mowing frames hold spare spots; the frame rule alone spared 52 of 300, 17.3 %)" in text
    assert "spots in 151 of 300 views, 12.9 % of the ground they saw spared" in text
    far = _density(patrol=150, mown=290, spared=10, rarity=rarity, patrol_bank=46, n=75)
    (said,) = warnings(DemoMetrics.of(LawnReport(**asdict(LAWN), frames=450), Observed(seen.decisions, {}, far), 1.0), DemoOptions())
    assert said.startswith("3.3 % of the mowing frames were spared by the frame rule alone, the rule aims at 20.0 %")
    assert not warnings(DemoMetrics.of(LawnReport(**asdict(LAWN), frames=450), seen, 1.0), DemoOptions())  # 17.3 %: near its aim


def test_metrics_without_a_density_answer_or_actuator_heartbeat(tmp_path):
    lawn = LawnReport(**asdict(LAWN), frames=6)
    metrics = DemoMetrics.of(lawn, Observed(decisions=DecisionCounts(), beats={}, density=None), wall_time_s=1.0)
    assert (metrics.sigma_d_patrol, metrics.tau, metrics.k, metrics.camera_to_blade_latency_ms) == (None, None, None, {})
    assert "σ_D = None, τ = None (None, k = None, None)" in summary(metrics, tmp_path)
    assert "p50 nan ms" in summary(metrics, tmp_path)
    assert warnings(metrics, DemoOptions()) == [
        "the density service did not answer at the end, so σ_D and τ are unknown (see logs/density.log)"]


def _metrics(density: DensityStats, mow: int, spare: int) -> DemoMetrics:
    seen = Observed(decisions=DecisionCounts(patrol=40, mow=mow, spare=spare), beats={}, density=density)
    return DemoMetrics.of(LawnReport(**asdict(LAWN), frames=40 + mow + spare), seen, wall_time_s=1.0)


def test_a_tau_never_set_is_said_and_why():
    m = _metrics(_density(stage="patrol", tau=None, n=6, sigma_d_patrol=None, patrol_bank=None), 0, 0)
    (line,) = warnings(m, DemoOptions())
    assert line.startswith("τ was never set, so the blades stayed off after the patrol: the density's bank held 6 points")
    assert "needs k + 1 = 11" in line and "--patrol" in line


@pytest.mark.parametrize("spare, said", [(5, True), (30, False), (80, True)], ids=["far-below", "near", "far-above"])
def test_a_spared_share_far_from_the_rules_aim_is_said(spare, said):
    m = _metrics(_density(patrol_bank=14, n=54), 150 - spare, spare)
    lines = warnings(m, DemoOptions())
    assert bool(lines) == said
    if said:
        assert f"of the mowing frames were spared, the rule aims at 20.0 %" in lines[0] and "patrol bank's 14 points" in lines[0]


@pytest.mark.parametrize(
    "args, words",
    [
        pytest.param(["--patrol", "5"], "--patrol 5 cannot set τ: the density needs at least k + 1 = 11 patrol views", id="short-patrol"),
        pytest.param(["--spare-share", "1.5"], "--spare-share 1.5: Input should be less than 1", id="share"),
        pytest.param(["--fps", "0"], "--fps 0.0: Input should be greater than 0", id="fps"),
        pytest.param(["--photos", "/nope"], "--photos /nope: no such folder", id="photos"),
    ],
)
def test_options_are_checked_before_any_process_starts(tmp_path, args, words):
    out = tmp_path / "demo"
    run = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(out), *args],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and run.stderr.startswith("biomow demo: ") and words in run.stderr, run.stderr
    assert not out.exists()  # nothing started, nothing written


def test_a_childs_own_error_line_is_what_the_demo_prints(tmp_path):
    log = tmp_path / "camera.log"
    log.write_text("12:00:00.000 INFO    biomow.camera: starting\nbiomow camera: PhotoError: cannot read image 'x.jpg'\n")
    assert last_error(log, "camera") == "biomow camera: PhotoError: cannot read image 'x.jpg'"
    log.write_text("12:00:00.000 INFO    biomow.camera: starting\n12:00:01.000 ERROR   biomow.camera: source failed\nbye\n")
    assert last_error(log, "camera") == "12:00:01.000 ERROR   biomow.camera: source failed"


@pytest.fixture(scope="module")
def short_demo(tmp_path_factory):
    """One short demo run (30 patrol + 60 mowing frames) that the tests below read: (its folder, its stdout)."""
    out = tmp_path_factory.mktemp("short-demo") / "demo"
    run = subprocess.run(
        [sys.executable, "-m", "services.tools.demo", "--out", str(out), "--patrol", "30", "--mow", "60"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    return out, run.stdout


@pytest.mark.process
def test_short_demo_writes_map_metrics_and_recording(short_demo):
    out, stdout = short_demo
    assert "plants preserved" in stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 90
    assert metrics["decisions"]["patrol"] == 30 and metrics["decisions"]["mow"] + metrics["decisions"]["spare"] == 60
    assert 0 <= metrics["plant_area_preserved"] <= 1 and 0 <= metrics["grass_area_mown"] <= 1
    assert metrics["sigma_d_patrol"] > 0 and metrics["tau"] > 0
    logged = next(line for line in (out / "logs" / "density.log").read_text().splitlines() if "patrol done" in line)
    assert f"σ_D={metrics['sigma_d_patrol']:.4g}," in logged  # the patrol's σ_D, as the density said when it set τ
    assert metrics["camera_to_blade_latency_ms"]["p99"] > 0
    image = cv2.imread(str(out / "map.png"))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 300
    assert list(out.glob("*.mcap")), "the recorder wrote no MCAP file"


@pytest.mark.process
def test_places_png_counts_the_decisions_the_summary_counts(short_demo):
    """One story (issue 35): places.png, ``biomow map`` of the recording and the summary count the same decisions."""
    from services.tools.map.sources import RECORDING_COUNTS, from_recording

    out, stdout = short_demo
    d = json.loads((out / "metrics.json").read_text())["decisions"]
    line = next(line for line in stdout.splitlines() if "places.png" in line)
    assert f"; {d['mow']} mow / {d['spare']} spare {RECORDING_COUNTS}" in line, line
    assert f"decisions: {d['patrol']} patrol, {d['mow']} mow, {d['spare']} spare (" in stdout
    assert from_recording(next(out.glob("*.mcap"))).decisions() == (d["mow"], d["spare"])  # what biomow map draws
    assert cv2.imread(str(out / "places.png")) is not None


@pytest.mark.process
def test_the_docs_demo_samples_have_the_shape_of_its_output(short_demo):
    """README's and first-hour's sample summaries (bench/docs_samples.py) print the lines and fields a run prints now."""
    from bench.docs_samples import SAMPLES, block_of, skeleton

    printed = skeleton(SAMPLES["first-hour-demo"].select(short_demo[1].splitlines()))
    for name in ("readme-demo", "first-hour-demo"):
        assert skeleton(block_of(SAMPLES[name].page, name)) == printed, f"{name}: run python bench/docs_samples.py {name}"


def test_the_map_title_gives_the_plants_preserved_of_all_and_of_those_driven_over():
    from shared.lawn import format_metrics

    assert format_metrics(LAWN).startswith("plants preserved 90.0 % (80.0 % of those driven over) · grass mown 50.0 %")


def test_a_photo_the_camera_could_not_read_is_refused_before_launch(tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "grass_01.jpg").write_bytes(b"not a jpeg")
    run = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(tmp_path / "demo"), "--photos", str(tmp_path / "photos")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "1 file(s) are no image OpenCV can read, e.g." in run.stderr and "grass_01.jpg" in run.stderr
    assert not (tmp_path / "demo").exists()


def test_the_summary_lists_services_in_start_order_whatever_order_their_heartbeats_came_in():
    # heartbeats arrive in any order; the summary's "frames dropped" printed them so, and its docs sample test failed now and then
    from services.tools.demo.report import _start_ordered

    heard = ["recorder", "density", "camera", "router", "bridge", "embedder", "actuator"]
    assert _start_ordered(heard) == ["router", "actuator", "density", "embedder", "camera", "recorder", "bridge"]
    assert _start_ordered(reversed(heard)) == _start_ordered(heard)
