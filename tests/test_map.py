"""``biomow map``: the biodiversity map from a density state directory and from a recording."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.tools.map.__main__ import cli
from services.tools.map.plot import place_grids
from services.tools.map.sources import RECORDING_COUNTS, STATE_COUNTS, MapSourceError, from_recording, from_state_dir
from shared.codec import encode
from shared.density import DensitySettings
from shared.density.core import DensityCore
from shared.density.places import PlaceSettings
from shared.density.settings import DensityCoreSettings, PatrolSettings
from shared.density.store import BankStore
from shared.messages import Decision, Embedding, FrameRef, Pose
from shared.recording import RecordingWriter, Sample

DIM = 8


def _state_dir(tmp_path, with_places=True):
    rng = np.random.default_rng(0)
    core = DensityCore(
        DensityCoreSettings(density=DensitySettings(k=3, update="per-place"), patrol=PatrolSettings(switch_after_n=20)),
        BankStore(tmp_path / "state"),
    )
    core.restore()
    for i in range(40):
        where = (0.25 + 0.5 * (i % 5), 0.25 + 0.5 * (i // 5 % 4)) if with_places else None
        core.accept(rng.normal(5, 1, DIM).astype(np.float32), "b", "h", DIM, where=where, t=1000.0 + i)
        if core.patrol_done():
            core.start_mowing()
    core.snapshot_if_due(force=True)
    expected = core.stats().places
    core.store.close()
    return tmp_path / "state", expected


def test_the_map_of_a_state_dir_is_what_density_stats_reports(tmp_path):
    state, expected = _state_dir(tmp_path)
    pm = from_state_dir(state)
    assert pm.places == expected and len(pm.places) == 20 and pm.cell_m == 0.5
    mown, spared = pm.decisions()
    assert pm.caption() == f"20 places of 0.5 m; {mown} mow / {spared} spare {STATE_COUNTS}"  # says it counts frame decisions
    grids, extent = place_grids(pm)
    assert grids["visits"].shape == (4, 5) and np.nansum(grids["visits"]) == 40
    assert extent == (0.0, 2.5, 2.0, 0.0)
    out = tmp_path / "map.png"
    assert cli([str(state), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_state_dir_without_places_or_snapshot_is_refused_with_why(tmp_path, capsys):
    state, _ = _state_dir(tmp_path, with_places=False)
    with pytest.raises(MapSourceError, match="never had a pose"):
        from_state_dir(state)
    assert cli([str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli([str(tmp_path / "empty")]) == 2
    assert "no bank.snap" in capsys.readouterr().err


def test_the_map_of_a_recording_joins_decisions_and_embeddings_to_poses(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "session.mcap"
    base = time.monotonic_ns()
    with RecordingWriter(path) as w:
        for i in range(30):
            mono = base + i * 500_000_000
            now = time.time_ns()
            x = 0.1 + 0.2 * i  # straight along y = 1, heading +x; places of 0.5 m ahead by 0.3
            w.write(Sample("biomow/mower/localisation/pose", encode(Pose(robot_id="mower", seq=i, time_ns=now, mono_ns=mono, x=x, y=1.0, heading=0.0)), now, now))
            ref = FrameRef(robot_id="mower", camera_id="front", seq=i, capture_ns=now, capture_mono_ns=mono)
            w.write(Sample("biomow/mower/embedder/embedding", encode(Embedding(frame=ref, backbone="b", weights_hash="h", dim=DIM, vector=rng.normal(5, 1, DIM).astype(np.float32), inference_ms=1.0)), now, now))
            stage, action = ("patrol", "spare") if i < 10 else ("mow", "spare" if i % 3 == 0 else "mow")
            w.write(Sample("biomow/mower/density/decision", encode(Decision(frame=ref, stage=stage, density=None if i < 10 else 1.0, tau=None if i < 10 else 1.0, action=action, reason="t")), now, now))
        ref = FrameRef(robot_id="mower", camera_id="front", seq=99, capture_ns=now, capture_mono_ns=base + 99 * 10**9)
        w.write(Sample("biomow/mower/density/decision", encode(Decision(frame=ref, stage="mow", density=1.0, tau=1.0, action="mow", reason="t")), now, now))
    pm = from_recording(path, PlaceSettings(cell_m=0.5, view_ahead_m=0.3))
    assert sum(p.visits for p in pm.places) == 30
    assert sum(p.mown for p in pm.places) == 14 and sum(p.spared for p in pm.places) == 6
    assert pm.decisions() == (14, 6) and pm.caption().endswith(f"14 mow / 6 spare {RECORDING_COUNTS}")  # the published ones
    assert {p.y for p in pm.places} == {1.25}
    assert min(p.x for p in pm.places) == 0.25  # first view at 0.1 + 0.3 = 0.4 m
    assert any(p.local_sigma_d is not None for p in pm.places)
    assert any("without a pose" in n for n in pm.notes)
    assert cli([str(path), "--out", str(tmp_path / "m.png"), "--cell", "0.25"]) == 0


def test_a_recording_without_poses_says_so(tmp_path, capsys):
    path = tmp_path / "nopose.mcap"
    with RecordingWriter(path) as w:
        now = time.time_ns()
        ref = FrameRef(robot_id="mower", camera_id="front", seq=0, capture_ns=now, capture_mono_ns=1)
        w.write(Sample("biomow/mower/density/decision", encode(Decision(frame=ref, stage="mow", density=1.0, tau=1.0, action="mow", reason="t")), now, now))
    assert cli([str(path)]) == 2
    assert "holds no poses" in capsys.readouterr().err
    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert cli([str(tmp_path / "junk.mcap")]) == 2


def test_views_journalled_since_the_snapshot_are_counted_without_touching_the_journal(tmp_path):
    state, _ = _state_dir(tmp_path)
    core = DensityCore(
        DensityCoreSettings(density=DensitySettings(k=3, update="per-place"), patrol=PatrolSettings(switch_after_n=20)),
        BankStore(state),
    )
    core.restore()
    rng = np.random.default_rng(9)
    for i in range(3):
        core.accept(rng.normal(5, 1, DIM).astype(np.float32), "b", "h", DIM, where=(0.25, 0.25), t=2000.0 + i)
    journal = state / "journal.bin"
    before = journal.read_bytes()
    pm = from_state_dir(state)  # the service still holds the state directory
    assert "3 views journalled since the snapshot are not drawn" in pm.notes
    assert journal.read_bytes() == before
    core.store.close()
