"""``biomow evaluate``'s two modes: the frozen patrol bank (default) and ``--sequential``.

The dandelion effect of issue #13: a rare patch seen again and again is spared every time against
the frozen patrol bank, but under the service's ``replace-oldest`` update its own earlier views
fill the bank, it comes to look common and is mown. Arrays for the rule, real embeddings of
simulated lawn views for the command.

The rarity map beside it (issue 21): the patrol's patch features (real EfficientNet-Lite0 weights)
become a patch memory, each frame's patches are judged against it in the same mode, and the map's
verdict goes into the CSV and the summary.
"""

from __future__ import annotations

import csv
import subprocess
import sys

import cv2
import numpy as np
import pytest

from services.tools.evaluate.__main__ import COLUMNS, MAP_COLUMNS, parse_args
from services.tools.evaluate.modes import decide_frames, judge_maps, patch_memory
from services.tools.evaluate.patch_cache import cache_file, patches_of
from shared.backbones import EfficientNetLite0Settings, load_backbone
from shared.density import DensitySettings, MemoryBank, NotCalibrated
from shared.density.patches import PatchMemory
from shared.density.settings import CappedDeviationRule, GrassDeviationRule, PatchSettings
from shared.lawn import Lawn, LawnSettings, PlantSettings, Robot, RobotSettings, ViewSettings, render_view, view_truth
from tests.harness import REPO

DIM = 16
COPIES = 15
SPOT = ((2, 6), (8, 12))  # rows, columns of the 14 x 14 patch grid the pasted flowers cover (upper right)


def patrol_bank(update: str = "replace-oldest", seed: int = 0) -> MemoryBank:
    """A calibrated bank of 60 'grass' points around the origin (k = 10, τ = patrol mean)."""
    bank = MemoryBank(DIM, DensitySettings(update=update))
    bank.add(np.random.default_rng(seed).normal(size=(60, DIM)).astype(np.float32))
    bank.calibrate()
    return bank


def rare_point() -> np.ndarray:
    """A 'dandelion': far from every grass point."""
    f = np.zeros(DIM, np.float32)
    f[0] = 12.0
    return f


# ------------------------------------------------------------------ the rule, on arrays


def test_frozen_spares_every_copy_of_a_rare_patch():
    bank = patrol_bank()
    decisions = decide_frames(bank, np.tile(rare_point(), (COPIES, 1)), "frozen")
    assert [d.action for d in decisions] == ["spare"] * COPIES
    assert len({d.density for d in decisions}) == 1  # each copy sees the same patrol bank


def test_sequential_replace_oldest_learns_to_mow_a_rare_patch():
    bank = patrol_bank("replace-oldest")
    decisions = decide_frames(bank, np.tile(rare_point(), (COPIES, 1)), "sequential")
    actions = [d.action for d in decisions]
    assert actions[0] == "spare"
    assert actions[-5:] == ["mow"] * 5  # k = 10 copies in the bank: ρ = k / ε
    assert [d.density for d in decisions] == sorted(d.density for d in decisions)


def test_sequential_with_update_none_is_frozen():
    frames = np.vstack([np.tile(rare_point(), (COPIES, 1)), np.random.default_rng(5).normal(size=(20, DIM))])
    frozen = decide_frames(patrol_bank("none"), frames, "frozen")
    sequential = decide_frames(patrol_bank("none"), frames, "sequential")
    assert [d.action for d in frozen] == [d.action for d in sequential]
    np.testing.assert_allclose([d.density for d in frozen], [d.density for d in sequential], rtol=1e-12)


def test_frozen_never_changes_the_bank_and_matches_decide():
    bank = patrol_bank()
    before_vectors, before_ids = bank.vectors.copy(), bank.ids.copy()
    frames = np.vstack([np.tile(rare_point(), (COPIES, 1)), np.random.default_rng(1).normal(size=(30, DIM))])
    decisions = decide_frames(bank, frames, "frozen")
    np.testing.assert_array_equal(bank.vectors, before_vectors)
    np.testing.assert_array_equal(bank.ids, before_ids)
    one_by_one = [bank.decide(f) for f in frames]
    assert [d.action for d in decisions] == [d.action for d in one_by_one]
    np.testing.assert_allclose([d.density for d in decisions], [d.density for d in one_by_one], rtol=1e-12)
    assert {d.tau for d in decisions} == {bank.tau}


def test_frozen_is_invariant_to_frame_order_sequential_is_not():
    rng = np.random.default_rng(2)
    near_rare = rare_point() + rng.normal(scale=0.05, size=DIM).astype(np.float32)
    frames = np.vstack([np.tile(rare_point(), (12, 1)), near_rare, rng.normal(size=(20, DIM))]).astype(np.float32)
    order = rng.permutation(len(frames))
    order = np.concatenate([[12], order[order != 12]])  # the near-rare frame first, then shuffled
    frozen = decide_frames(patrol_bank(), frames, "frozen")
    shuffled = decide_frames(patrol_bank(), frames[order], "frozen")
    assert [frozen[i].action for i in order] == [d.action for d in shuffled]
    np.testing.assert_allclose([frozen[i].density for i in order], [d.density for d in shuffled], rtol=1e-12)
    # The same frames in sequence: the near-rare frame is spared when seen first, mown after 12 copies.
    assert decide_frames(patrol_bank(), frames, "sequential")[12].action == "mow"
    assert decide_frames(patrol_bank(), frames[order], "sequential")[0].action == "spare"


def test_uncalibrated_bank_and_unknown_mode_are_refused():
    bank = MemoryBank(DIM, DensitySettings())
    bank.add(np.random.default_rng(0).normal(size=(20, DIM)).astype(np.float32))
    with pytest.raises(NotCalibrated, match="calibrate"):
        decide_frames(bank, np.zeros((1, DIM), np.float32), "frozen")
    with pytest.raises(ValueError, match="frozen, sequential"):
        decide_frames(patrol_bank(), np.zeros((1, DIM), np.float32), "evolving")  # type: ignore[arg-type]


# ------------------------------------------------------------------ the command, on real embeddings


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    """patrol/ (a grass-only lawn), rare/ (15 copies of one flowery view), drive/ and the same
    drive frames under reversed names in drive-reversed/ (the name after '_' identifies a frame),
    spot/ (6 more views of the patrol's grass, and the first of them again as 6_spot.jpg with a
    piece of the flowery view pasted over ``SPOT``).
    """
    root = tmp_path_factory.mktemp("views")
    for name in ("patrol", "rare", "drive", "drive-reversed", "spot"):
        (root / name).mkdir()
    grass = Lawn.generate(LawnSettings(seed=2, resolution=200, plants=PlantSettings(cover=0.0)))
    robot = Robot(RobotSettings(seed=2), grass.width_m, grass.height_m)
    for i in range(60):
        cv2.imwrite(str(root / "patrol" / f"{i:03d}.jpg"), render_view(grass, robot.step(0.5)))
    more = [render_view(grass, robot.step(0.5)) for _ in range(6)]
    meadow = Lawn.generate(LawnSettings(seed=3, resolution=200, plants=PlantSettings(cover=0.5)))
    robot = Robot(RobotSettings(seed=3), meadow.width_m, meadow.height_m)
    flowery = max((robot.step(0.5) for _ in range(40)), key=lambda p: view_truth(meadow, p, ViewSettings()))
    rare = render_view(meadow, flowery)
    for i, image in enumerate(more):
        cv2.imwrite(str(root / "spot" / f"{i}_grass.jpg"), image)
    (r0, r1), (c0, c1) = SPOT
    h, w = rare.shape[:2]
    ys, xs = slice(r0 * h // 14, r1 * h // 14), slice(c0 * w // 14, c1 * w // 14)
    spot = more[0].copy()
    spot[ys, xs] = rare[ys, xs]
    cv2.imwrite(str(root / "spot" / "6_spot.jpg"), spot)
    for i in range(COPIES):
        cv2.imwrite(str(root / "rare" / f"{i:03d}.jpg"), rare)
    mixed = Lawn.generate(LawnSettings(seed=4, resolution=200))
    robot = Robot(RobotSettings(seed=4), mixed.width_m, mixed.height_m)
    drive = [render_view(mixed, robot.step(0.5)) for _ in range(20)] + [rare] * 3
    for i, image in enumerate(drive):
        cv2.imwrite(str(root / "drive" / f"{i:03d}_{i:03d}.jpg"), image)
        cv2.imwrite(str(root / "drive-reversed" / f"{len(drive) - i:03d}_{i:03d}.jpg"), image)
    return root


def evaluate(views, frames: str, out, *extra: str) -> tuple[subprocess.CompletedProcess, list[dict[str, str]]]:
    run = subprocess.run(
        [sys.executable, "-m", "services.cli", "evaluate", "--patrol", str(views / "patrol"),
         "--frames", str(views / frames), "--out", str(out), "--cache", str(views / "cache"), *extra],
        cwd=REPO, capture_output=True, text=True, timeout=240,
    )
    assert run.returncode == 0, run.stderr
    return run, list(csv.DictReader(out.open()))


def test_evaluate_default_is_the_frozen_patrol_bank(views, tmp_path):
    run, rows = evaluate(views, "rare", tmp_path / "frozen.csv")
    assert "mode=frozen" in run.stdout and "bank frozen after patrol" in run.stdout
    assert "not exercised offline" not in run.stdout
    assert f"{COPIES} frames: 0 mow, {COPIES} spare" in run.stdout
    assert {r["mode"] for r in rows} == {"frozen"} and len(rows) == COPIES
    assert {r["action"] for r in rows} == {"spare"}


def test_evaluate_sequential_mows_the_rare_patch_it_keeps_seeing(views, tmp_path):
    """The issue-13 effect with the old default bank (replace-oldest, τ = patrol mean)."""
    config = tmp_path / "old-default.toml"
    config.write_text('[density]\nupdate = "replace-oldest"\ntau = { rule = "patrol-mean" }\n')
    run, rows = evaluate(views, "rare", tmp_path / "sequential.csv", "--sequential", "--config", str(config))
    assert "mode=sequential" in run.stdout and "updated by replace-oldest" in run.stdout
    assert {r["mode"] for r in rows} == {"sequential"} and len(rows) == COPIES
    actions = [r["action"] for r in rows]
    assert actions[0] == "spare" and actions[-1] == "mow"
    assert sum(a == "mow" for a in actions) >= COPIES - 10  # mown at the latest once k = 10 copies are in the bank


def test_evaluate_sequential_takes_the_learn_margin_as_the_service_does(views, tmp_path):
    """Issue 37: with the margin the copies never enter the bank, so none is mown (it was ignored before)."""
    config = tmp_path / "old-default.toml"
    config.write_text('[density]\nupdate = "replace-oldest"\ntau = { rule = "patrol-mean" }\n')
    run, rows = evaluate(views, "rare", tmp_path / "margin.csv", "--sequential", "--config", str(config),
                         "--set", "density.learn_margin=1.5", "--no-heatmap")
    assert "learn margin 1.5" in run.stdout
    assert [r["action"] for r in rows] == ["spare"] * COPIES


def test_evaluate_sequential_with_the_default_bank_keeps_sparing_the_patch_it_keeps_seeing(views, tmp_path):
    """per-place without a pose (image folders have none) falls back to novelty: the copies overwrite one slot."""
    run, rows = evaluate(views, "rare", tmp_path / "sequential.csv", "--sequential")
    assert "mode=sequential" in run.stdout and "updated by per-place" in run.stdout
    assert "the density service's core" in run.stdout
    assert "not exercised offline: overgrowth.max_unmown_days (no poses: no places)" in run.stdout
    assert [r["action"] for r in rows] == ["spare"] * COPIES


def test_evaluate_frozen_ignores_frame_order(views, tmp_path):
    frame_id = lambda row: row["path"].rsplit("_", 1)[1]  # noqa: E731
    _, forward = evaluate(views, "drive", tmp_path / "forward.csv")
    _, backward = evaluate(views, "drive-reversed", tmp_path / "backward.csv")
    assert [r["path"].rsplit("/", 1)[1] for r in backward][0].startswith("001_")  # really the reverse order
    by_id = {frame_id(r): (r["action"], r["density"]) for r in forward}
    assert by_id == {frame_id(r): (r["action"], r["density"]) for r in backward}
    assert {a for a, _ in by_id.values()} == {"mow", "spare"}


def test_evaluate_help_documents_both_modes(capsys):
    with pytest.raises(SystemExit) as exit_:
        parse_args(["--help"])
    assert exit_.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--sequential" in text and "frozen" in text and "density.update" in text
    assert "frame order does not matter" in text and "the density service's own core" in text


# ------------------------------------------------------------------ the rarity map


@pytest.fixture(scope="module")
def lite0():
    return load_backbone(EfficientNetLite0Settings(warmup=False))


def names(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


#: the map's mechanism at a strict τ: the shipped capped-deviation (z 2) also spares some of this synthetic grass
STRICT = PatchSettings(tau=GrassDeviationRule(z=6))
STRICT_SET = ("--set", "patches.tau.rule=grass-deviation", "--set", "patches.tau.z=6")


def test_a_photo_with_a_distinct_patch_gets_that_patch_spared(views, lite0, tmp_path):
    patrol = patches_of(views / "patrol", names(views / "patrol"), lite0, tmp_path)
    memory = patch_memory(patrol, STRICT)
    assert patrol.shape == (60, 14, 14, lite0.patch_dim) and memory.tau is not None
    photos = names(views / "spot")
    maps = dict(zip(photos, judge_maps(memory, patches_of(views / "spot", photos, lite0, tmp_path), "frozen")))
    (r0, r1), (c0, c1) = SPOT
    spot = maps.pop("6_spot.jpg")
    assert spot.action == "spare" and spot.spared[r0:r1, c0:c1].all()
    assert not spot.spared[9:].any() and not spot.spared[:, :4].any()  # the grass well away from it: mown
    assert {v.action for v in maps.values()} == {"mow"}  # the same view without the flowers, and the other grass


def test_sequential_maps_learn_the_grass_and_frozen_ones_do_not():
    rng = np.random.default_rng(0)
    patrol = rng.normal(size=(12, 4, 4, 8)).astype(np.float32)
    views = rng.normal(size=(5, 4, 4, 8)).astype(np.float32)
    frozen, sequential = patch_memory(patrol, STRICT), patch_memory(patrol, STRICT)
    before = frozen.state().memory
    a, b = judge_maps(frozen, views, "frozen"), judge_maps(sequential, views, "sequential")
    np.testing.assert_array_equal(frozen.state().memory, before)
    assert frozen.learned == 0 and sequential.learned > 0
    np.testing.assert_array_equal(a[0].density, b[0].density)  # the first view meets the same memory
    with pytest.raises(ValueError, match="frozen, sequential"):
        judge_maps(PatchMemory((4, 4), 8), views, "evolving")  # type: ignore[arg-type]


def test_patches_are_cached_and_a_cache_of_another_kind_is_computed_again(views, lite0, tmp_path, caplog, monkeypatch):
    photos = names(views / "spot")
    first = patches_of(views / "spot", photos, lite0, tmp_path)
    assert first.dtype == np.float16 and first.shape == (7, 14, 14, lite0.patch_dim)
    with monkeypatch.context() as m:
        m.setattr(lite0, "embed_images_with_patches", lambda *a, **k: pytest.fail("a forward pass despite the cache"))
        np.testing.assert_array_equal(patches_of(views / "spot", photos[::-1], lite0, tmp_path), first[::-1])
    path = cache_file(tmp_path, lite0, views / "spot")
    path.write_bytes(b"an older format")
    again = patches_of(views / "spot", photos, lite0, tmp_path)
    assert f"patch cache {path} is not usable" in caplog.text and "computing the patches again" in caplog.text
    np.testing.assert_array_equal(again, first)


def test_evaluate_writes_the_rarity_maps_verdict_beside_the_frames(views, tmp_path):
    out = tmp_path / "spot.csv"
    run, rows = evaluate(views, "spot", out, *STRICT_SET)
    assert list(rows[0]) == COLUMNS + MAP_COLUMNS and len(rows) == 7
    by_name = {r["path"].rsplit("/", 1)[1]: r for r in rows}
    spot = by_name.pop("6_spot.jpg")
    assert spot["map_action"] == "spare" and int(spot["map_spared_cells"]) >= 16 and float(spot["map_spared_share"]) >= 16 / 196
    assert float(spot["map_min_rho"]) <= float(spot["map_tau"])
    assert {r["map_action"] for r in by_name.values()} == {"mow"}
    map_spares, frame_spares = sum(r["map_action"] == "spare" for r in rows), sum(r["action"] == "spare" for r in rows)
    line = next(s for s in run.stdout.splitlines() if "rarity map" in s)
    assert "rarity map (14x14 cells" in line and "grass-deviation z=6" in line and "memory frozen after patrol" in line
    assert f"{map_spares} of 7 frames spare" in line and f"the frame decision spares {frame_spares}:" in line
    assert cv2.imread(str(out.with_suffix(".png"))) is not None


def test_evaluate_no_heatmap_leaves_the_map_out(views, tmp_path):
    run, rows = evaluate(views, "spot", tmp_path / "plain.csv", "--no-heatmap", "--cache", str(tmp_path / "cache"))
    assert list(rows[0]) == COLUMNS + MAP_COLUMNS and {r[c] for r in rows for c in MAP_COLUMNS} == {""}
    assert "rarity map" not in run.stdout and "patches" not in run.stderr
    assert not list((tmp_path / "cache").rglob("patches/*.npz"))


def test_evaluate_takes_the_maps_settings_from_the_files_patches_table(views, tmp_path):
    """Too few patrol views for the map: the frame decisions stand, the map is left out with why."""
    config = tmp_path / "density.toml"
    config.write_text("[patches]\nmin_patrol_views = 100\n")
    run, rows = evaluate(views, "spot", tmp_path / "few.csv", "--config", str(config))
    assert "no rarity map: the patch memory needs at least 100 patrol views, it has 60" in run.stderr
    assert {r["map_action"] for r in rows} == {""} and {r["action"] for r in rows} <= {"mow", "spare"}
    bad = subprocess.run([sys.executable, "-m", "services.cli", "evaluate", "--patrol", str(views / "patrol"), "--frames",
                          str(views / "spot"), "--out", str(tmp_path / "bad.csv"), "--set", "patches.kk=5"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "patches.kk: unknown key; did you mean patches.k?" in bad.stderr


def test_the_summary_names_the_shipped_rule_and_its_numbers():
    from services.tools.evaluate.__main__ import _rule_of

    assert PatchSettings().tau == CappedDeviationRule(z=2, share=0.15)
    assert _rule_of(PatchSettings().tau) == "capped-deviation z=2, at most 15 %"
    assert _rule_of(GrassDeviationRule(z=6)) == "grass-deviation z=6"
