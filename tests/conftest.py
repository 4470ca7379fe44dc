"""Fixtures: real zenoh routers, clients and peers on ephemeral 127.0.0.1 ports, multicast off."""

from __future__ import annotations

import pytest

from shared.bus import BusSettings, free_tcp_port, open_session
from tests.harness import Router


@pytest.fixture
def router():
    r = Router().start()
    yield r
    r.stop()


@pytest.fixture
def bus(router) -> BusSettings:
    """Client settings for services under test, pointing at the test router."""
    return router.client_settings()


@pytest.fixture
def client(router):
    session = open_session(router.client_settings())
    yield session
    session.close()


@pytest.fixture
def peers():
    """Two plain peers, the second connected to the first (no router)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(BusSettings(mode="peer", listen=[endpoint], connect=[]))
    b = open_session(BusSettings(mode="peer", listen=["tcp/127.0.0.1:0"], connect=[endpoint], open_timeout_s=10))
    yield a, b
    b.close()
    a.close()
