"""What the Foxglove tests share: messages, a recording written by the recorder's own writer and its export.

Fixtures are imported by the modules that use them.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from services.tools.record.export import export
from shared.codec import encode
from shared.keys import Keys
from shared.messages import (
    BladeState, Decision, DensityStats, Embedding, Frame, FrameRef, Heartbeat, Pose, RarityMap, Stats,
)
from shared.recording import RecordingWriter, Sample
from tests.harness import REPO
from tests.jpegs import encode as jpeg

KEYS = Keys("mower")
T0 = 1_700_000_000_000_000_000
HEADINGS = [0.0, math.pi / 2, -3 * math.pi / 4, math.pi, 2.5]
#: the subprotocol foxglove-sdk ≥ 0.x speaks; the same protocol as foxglove.websocket.v1 under a new name.
SUBPROTOCOL = "foxglove.sdk.v1"


# -- messages --------------------------------------------------------------------------------
def ref(i: int) -> FrameRef:
    return FrameRef(robot_id="mower", camera_id="front", seq=i, capture_ns=T0 + i, capture_mono_ns=10 + i)


def image(i: int, width: int = 48, height: int = 32) -> bytes:
    rng = np.random.default_rng(i)
    return jpeg(rng.integers(0, 255, (height, width, 3), dtype=np.uint8))


def frame(i: int, data: bytes | None = None, width: int = 48, height: int = 32) -> Frame:
    return Frame(robot_id="mower", camera_id="front", seq=i, capture_ns=T0 + i, capture_mono_ns=10 + i,
                 width=width, height=height, data=data or image(i, width, height))


def pose(i: int, heading: float) -> Pose:
    return Pose(robot_id="mower", seq=i, time_ns=T0 + i, mono_ns=10 + i, x=1.5 * i - 2.0, y=-0.25 * i, heading=heading)


def decision(i: int) -> Decision:
    if i < 2:
        return Decision(frame=ref(i), stage="patrol", action="spare", reason="patrol")
    return Decision(frame=ref(i), stage="mow", density=1.0 + i, tau=3.0, action="mow" if 1.0 + i > 3.0 else "spare", reason="rho vs tau")


#: a rarity map's grid (rows far → near, columns left → right) and the cells spared in it: top-left, bottom-right.
GRID = (4, 6)
SPARED_CELLS = ((0, 0), (3, 5))
#: the steps of write_recording with a rarity map (mow stage); step 3 spares no cell, even steps carry lawn spots.
RARITY_STEPS = (2, 3, 4)
ANNOTATIONS = f"{KEYS.rarity}/annotations"
LAWN_SPOTS = f"{KEYS.rarity}/lawn_spots"


def rarity_map(i: int) -> RarityMap:
    """Frame i's rarity map: SPARED_CELLS spared (none at odd i > 2), lawn spots at even i."""
    density = np.full(GRID, 5.0, np.float32)
    cells = () if i % 2 and i > 2 else SPARED_CELLS
    for row, col in cells:
        density[row, col] = 1.0 + row / 2
    spared = density <= 3.0
    spots = np.array([[0.5 + row, -0.2 + col, 0.1] for row, col in cells], np.float32).reshape(-1, 3)
    lawn = np.array([[10.0 + i + row, 2.0 - col, 0.12] for row, col in cells], np.float32).reshape(-1, 3)
    return RarityMap(frame=ref(i), density=density, spared=spared, tau=3.0, action="spare" if cells else "mow",
                     spots=spots, lawn_spots=lawn if i % 2 == 0 else None)


def bad_rarity() -> bytes:
    """A RarityMap envelope whose spared grid does not match its density: decodes as ``invalid``."""
    envelope = msgpack.unpackb(encode(rarity_map(2)))
    envelope["body"]["spared"] = {"dtype": "|b1", "shape": [1], "data": b"\x01"}
    return msgpack.packb(envelope, use_bin_type=True)


def heartbeat(service: str, i: int) -> Heartbeat:
    return Heartbeat(service=service, robot_id="mower", time_ns=T0 + i, uptime_s=float(i), state="running",
                     counters={"received": i, "dropped": 0}, queue_depth=i % 3, latency_ms={"p50": 1.0, "p99": 4.5})


def density_stats() -> Stats:
    detail = DensityStats(stage="mow", n=40, dim=1280, tau=3.0, sigma_d=9.1, k=10, metric="l2", tau_rule="patrol-mean",
                          policy="replace", index="flat", quarantined=0, patrol=40, mown=3, spared=1)
    return Stats(heartbeat=heartbeat("density", 1), detail=detail)


# -- a recording, written by the recorder's own writer ----------------------------------------------
JUNK = b"\xc1 not a biomow message"


def write_recording(path: Path, n: int = len(HEADINGS), close: bool = True) -> list[Sample]:
    """n steps of frame, pose, (rarity map,) decision, blade state, heartbeat and embedding, one chunk each,
    plus a drop record, an undecodable payload and an invalid rarity map. Returns the samples in
    file order (drops excluded)."""
    samples: list[Sample] = []
    writer = RecordingWriter(path, metadata={"robot_id": "mower", "key": KEYS.everything}).open()
    for i in range(n):
        t = T0 + i * 100_000_000
        vector = np.linspace(0, 1, 8, dtype=np.float32) * i
        messages = [
            (KEYS.frame, frame(i, width=48 + 16 * i, height=32 + 8 * i)),
            (KEYS.pose, pose(i, HEADINGS[i % len(HEADINGS)])),
            *([(KEYS.rarity, rarity_map(i))] if i in RARITY_STEPS else []),
            (KEYS.decision, decision(i)),
            (KEYS.blade_state, BladeState(robot_id="mower", on=i % 2 == 1, reason="decision", time_ns=t, frame=ref(i), latency_ms=12.5)),
            (KEYS.heartbeat("density"), heartbeat("density", i)),
            (KEYS.embedding, Embedding(frame=ref(i), backbone="efficientnet-lite0", weights_hash="abc", dim=8, vector=vector, inference_ms=20.0)),
        ]
        for j, (key, message) in enumerate(messages):
            sample = Sample(key, encode(message), publish_ns=t + j + 7, log_ns=t + j)
            writer.write(sample)
            samples.append(sample)
        if i == 1:
            writer.write(Sample(KEYS.frame, JUNK, t + 50, t + 50))
            writer.write(Sample(KEYS.rarity, bad_rarity(), t + 55, t + 55))
            writer.write_drops(3, 3, "drop-oldest", "mower", log_ns=t + 60)
        writer.flush()
    if close:
        writer.close()
    else:
        writer.abandon()  # what a killed recorder leaves: its complete chunks, no summary
    return samples


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, list[Sample]]:
    path = tmp_path_factory.mktemp("rec") / "drive.mcap"
    return path, write_recording(path)


@pytest.fixture(scope="module")
def exported(recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("out") / "drive.foxglove.mcap"
    export(recording[0], out, progress=False)
    return out


def read_all(path: Path) -> list[tuple]:
    """(schema, channel, message) of every message in file order, by the official reader."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=False))


def decoded(path: Path, topic: str) -> list:
    with open(path, "rb") as f:
        return [d for _, _, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[topic], log_time_order=False)]


def added(n: int = len(HEADINGS)) -> int:
    """How many messages the export adds beside the recording's: rarity maps' annotations and lawn spots."""
    steps = [i for i in RARITY_STEPS if i < n]
    return len(steps) + sum(1 for i in steps if rarity_map(i).lawn_spots is not None)


def biomow(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=120)
