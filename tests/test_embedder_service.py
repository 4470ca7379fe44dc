"""Camera → embedder over real zenoh: an embedding per frame, right dim and hash; bad frames counted."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import zenoh

from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from services.embedder.service import main as embedder_main
from services.embedder.settings import EmbedderSettings
from shared.backbones.weights import file_sha256
from shared.backbones.registry import efficientnet_lite0_weights_path
from shared.codec import encode
from shared.keys import Keys
from shared.messages import Embedding, Frame, Heartbeat
from tests.harness import Collector, ServiceThread, wait_matched, wait_until

KEYS = Keys()


@pytest.fixture
def embedder(bus, client):
    """A running embedder (EfficientNet-Lite0, real weights), ready when its token is up."""
    alive = []
    token = client.liveliness().declare_subscriber(KEYS.alive("embedder"), lambda s: alive.append(s.kind), history=True)
    service = ServiceThread(embedder_main, EmbedderSettings(bus=bus, heartbeat_hz=10)).start()
    wait_until(lambda: zenoh.SampleKind.PUT in alive or not service.alive, timeout=120, what="embedder up")
    yield service
    service.shutdown(timeout=10)
    token.undeclare()


def test_every_frame_gets_an_embedding_with_dim_and_hash(embedder, bus, client):
    embeddings = Collector(client, KEYS.embedding, Embedding)
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=5, max_frames=15)).start()
    camera.join(timeout=30)
    got = embeddings.wait_for(15, timeout=30)
    assert [e.frame.seq for e in got] == list(range(15))
    expected_hash = file_sha256(efficientnet_lite0_weights_path())
    for e in got:
        assert e.backbone == "efficientnet-lite0" and e.dim == 1280 and e.vector.shape == (1280,)
        assert e.weights_hash == expected_hash
        assert np.all(np.isfinite(e.vector)) and np.linalg.norm(e.vector) > 0
    assert not np.allclose(got[0].vector, got[5].vector)


def _frame(seq: int, data: bytes, w: int = 64, h: int = 48) -> Frame:
    return Frame(robot_id="mower", camera_id="front", seq=seq, capture_ns=1, capture_mono_ns=1, width=w, height=h, data=data)


def test_bad_frames_are_rejected_counted_and_the_service_continues(embedder, client):
    embeddings = Collector(client, KEYS.embedding, Embedding)
    beats = Collector(client, KEYS.heartbeat("embedder"), Heartbeat)
    pub = wait_matched(client.declare_publisher(KEYS.frame))
    good = cv2.imencode(".jpg", np.full((240, 320, 3), 90, np.uint8))[1].tobytes()
    pub.put(encode(_frame(0, b"\xff\xd8\xff\xe0 not a jpeg")))
    pub.put(encode(_frame(1, good[: len(good) // 2])))
    pub.put(encode(_frame(2, cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))[1].tobytes())))
    pub.put(b"\x00garbage")
    pub.put(encode(_frame(3, good)))
    assert embeddings.wait_for(1, timeout=30)[0].frame.seq == 3
    hb = beats.wait_where(lambda h: h.counters.get("rejected", 0) >= 4)
    assert hb.counters["rejected_image"] == 3 and hb.counters["rejected_malformed"] == 1
    assert embedder.alive
