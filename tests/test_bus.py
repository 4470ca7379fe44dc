"""Sessions: loopback defaults, taken endpoints, any start order, router restarts, plain peers."""

from __future__ import annotations

import threading

import pytest

from services.camera.service import main as camera_main
from services.camera.settings import CameraSettings
from shared.bus import BusError, BusSettings, free_tcp_port, open_session
from shared.keys import Keys
from shared.messages import Frame
from tests.harness import Collector, Router, ServiceThread, wait_until


def test_taken_endpoint_is_a_clear_error(router):
    with pytest.raises(BusError, match="taken"):
        open_session(BusSettings(mode="router", listen=[router.endpoint], connect=[]))


def test_no_router_gives_up_after_open_timeout():
    with pytest.raises(BusError, match="no router reachable"):
        open_session(BusSettings(connect=[f"tcp/127.0.0.1:{free_tcp_port()}"], open_timeout_s=0.3))


def test_waiting_for_a_router_is_interruptible():
    stop = threading.Event()
    stop.set()
    with pytest.raises(BusError, match="stopped"):
        open_session(BusSettings(connect=[f"tcp/127.0.0.1:{free_tcp_port()}"]), stop)


def test_plain_peers_exchange_samples(peers):
    a, b = peers
    got = threading.Event()
    sub = b.declare_subscriber("t/x", lambda s: got.set())
    wait_until(lambda: (a.put("t/x", b"1"), got.is_set())[1], timeout=10, interval=0.05, what="peer sample")
    sub.undeclare()


def test_service_started_before_router_connects_when_it_comes_up():
    router = Router()
    bus = BusSettings(connect=[router.endpoint])
    camera = ServiceThread(camera_main, CameraSettings(bus=bus, fps=20)).start()
    try:
        router.start()
        listener = open_session(router.client_settings())
        frames = Collector(listener, Keys().frame, Frame)
        frames.wait_for(3, timeout=15)
        listener.close()
    finally:
        camera.shutdown()
        router.stop()


def test_services_ride_out_a_router_restart():
    router = Router().start()
    camera = ServiceThread(camera_main, CameraSettings(bus=router.client_settings(), fps=20)).start()
    listener = open_session(router.client_settings())
    try:
        frames = Collector(listener, Keys().frame, Frame)
        frames.wait_for(2, timeout=10)
        router.stop()
        seen = len(frames.messages)
        router = Router(router.port).start()
        wait_until(lambda: len(frames.messages) >= seen + 5, timeout=20, what="frames after router restart")
        seqs = [f.seq for f in frames.messages]
        assert seqs == sorted(seqs)
        assert camera.alive
    finally:
        camera.shutdown()
        listener.close()
        router.stop()
