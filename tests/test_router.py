"""The router's zenoh configuration: shared memory off unless asked, security untouched; a real router serves."""

from __future__ import annotations

import json
import threading

import pytest

from services.router.__main__ import RouterSettings, resolve_bus
from services.router.__main__ import main as router_main
from services.tools.certs.__main__ import cli as certs_cli
from shared.bus import BusSettings, free_tcp_port, open_session
from shared.config import load_settings
from tests.harness import ServiceThread, wait_matched


def shared_memory(settings: RouterSettings) -> bool:
    return json.loads(resolve_bus(settings).to_zenoh().get_json("transport/shared_memory/enabled"))


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    root = tmp_path_factory.mktemp("creds") / "c"
    assert certs_cli(["init", str(root), "--robot", "mower"]) == 0
    return root


def test_shared_memory_is_off_unless_asked():
    assert shared_memory(RouterSettings()) is False
    env = {"BIOMOW_ROUTER__SHARED_MEMORY": "true"}
    assert shared_memory(load_settings(RouterSettings, None, env_prefix="BIOMOW_ROUTER", environ=env)) is True


def test_secure_router_keeps_tls_and_access_control_with_shared_memory_off(creds):
    settings = RouterSettings.model_validate({"credentials": str(creds)})
    conf = resolve_bus(settings).to_zenoh()
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls", "quic"]
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]


def test_router_without_shared_memory_carries_large_payloads_between_clients():
    """Clients keep zenoh's default (shared memory on); through this router a 1 MB payload still arrives intact."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = ServiceThread(router_main, RouterSettings(bus=BusSettings(mode="router", listen=[endpoint]))).start()
    try:
        a = open_session(BusSettings(connect=[endpoint], open_timeout_s=10))
        b = open_session(BusSettings(connect=[endpoint], open_timeout_s=10))
        try:
            got: list[bytes] = []
            arrived = threading.Event()
            sub = b.declare_subscriber("t/big", lambda s: (got.append(s.payload.to_bytes()), arrived.set()))
            payload = bytes(range(256)) * 4096
            wait_matched(a.declare_publisher("t/big")).put(payload)
            assert arrived.wait(10) and got == [payload]
            sub.undeclare()
        finally:
            a.close()
            b.close()
    finally:
        router.shutdown()
