"""``biomow foxglove`` live: the real process against a real router, read by a WebSocket client.

The client speaks Foxglove's protocol (advertise → subscribe → binary message data); which
browser pages may connect (issue 26.5), and the options.
"""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import signal
import struct
import subprocess
import sys
import threading
import time
from contextlib import ExitStack

import cv2
import jsonschema
import numpy as np
import pytest
from mcap.records import Schema as McapSchema
from mcap_protobuf.decoder import DecoderFactory
from websockets.exceptions import WebSocketException
from websockets.sync.client import connect

from services.tools.foxglove.bridge import FoxgloveBridge
from services.tools.foxglove.options import FoxgloveArgumentError, options_of, parse_args
from shared.bus import free_tcp_port
from shared.codec import encode
from shared.messages import (
    BladeState, Decision, FrameRef,
)
from tests.harness import REPO, Upstream, wait_until

from tests.foxglove_rig import KEYS, biomow, SUBPROTOCOL, frame, pose, decision, density_stats, JUNK
from tests.foxglove_rig import ANNOTATIONS, GRID, LAWN_SPOTS, rarity_map, ref


# -- live: a Foxglove WebSocket client ------------------------------------------------------------
class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol: channels advertised, subscribe, binary message data."""

    def __init__(self, url: str, timeout: float = 60.0, origin: str | None = None) -> None:
        deadline = time.monotonic() + timeout
        self._stack = ExitStack()
        while True:
            try:
                self.ws = self._stack.enter_context(connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5, origin=origin))
                break
            except (OSError, WebSocketException):
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.channels: dict[str, dict] = {}
        self._subscriptions: dict[int, dict] = {}
        self.messages: list[tuple[str, int, bytes]] = []

    def pump(self, timeout: float = 0.1) -> None:
        """Read what the server sent within ``timeout``: advertisements and message data."""
        try:
            raw = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return
        if isinstance(raw, str):
            op = json.loads(raw)
            if op["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in op["channels"]})
            return
        opcode, sub, log_time = struct.unpack_from("<BIQ", raw)
        assert opcode == 1, "message data"
        self.messages.append((self._subscriptions[sub]["topic"], log_time, raw[13:]))

    def wait_channels(self, topics: list[str], timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            assert time.monotonic() < deadline, f"advertised {sorted(self.channels)}, not all of {topics}"
            self.pump()

    def subscribe(self, topics: list[str]) -> None:
        subs = [{"id": len(self._subscriptions) + i + 1, "channelId": self.channels[t]["id"]} for i, t in enumerate(topics)]
        self._subscriptions.update({s["id"]: self.channels[t] for s, t in zip(subs, topics)})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def received(self, topic: str) -> list[bytes]:
        return [data for t, _, data in self.messages if t == topic]

    def protobuf(self, topic: str, data: bytes):
        channel = self.channels[topic]
        schema = McapSchema(id=channel["id"], name=channel["schemaName"], encoding=channel["schemaEncoding"],
                            data=base64.b64decode(channel["schema"]))
        return DecoderFactory().decoder_for(channel["encoding"], schema)(data)

    def close(self) -> None:
        self._stack.close()


def publish_until(client_session, messages: dict[str, object], fox: FoxgloveClient, until: list[str], timeout: float = 30.0) -> None:
    """Publish each message on its key until every topic in ``until`` reached the client.

    A subscription takes effect some time after it is sent, and nothing before it reaches the
    client, so the messages are sent again (once per 0.2 s) until they arrive.
    """
    publishers = {key: client_session.declare_publisher(key) for key in messages}
    deadline = time.monotonic() + timeout
    try:
        wait_until(lambda: all(p.matching_status.matching for p in publishers.values()), what="the bridge's subscribers")
        next_put = 0.0
        while not all(fox.received(t) for t in until):
            assert time.monotonic() < deadline, f"received {[t for t, _, _ in fox.messages]}, not all of {until}"
            if time.monotonic() >= next_put:
                for key, message in messages.items():
                    publishers[key].put(message if isinstance(message, bytes) else encode(message))
                next_put = time.monotonic() + 0.2
            fox.pump(0.05)
    finally:
        for publisher in publishers.values():
            publisher.undeclare()


def test_biomow_foxglove_serves_frames_poses_and_decisions_live(router, client):
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "foxglove", "--connect", router.endpoint, "--port", str(port), "--stats-hz", "0"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    fox = None
    try:
        fox = FoxgloveClient(f"ws://127.0.0.1:{port}")
        refused_handshake(f"ws://127.0.0.1:{port}", "https://evil.example")
        topics = [KEYS.frame, KEYS.pose, KEYS.decision]
        fox.wait_channels(topics)
        assert fox.channels[KEYS.frame]["schemaName"] == "foxglove.CompressedImage"
        assert fox.channels[KEYS.pose]["schemaName"] == "foxglove.FrameTransform"
        assert (fox.channels[KEYS.decision]["schemaName"], fox.channels[KEYS.decision]["encoding"]) == ("biomow.Decision", "json")
        fox.subscribe(topics)
        sent_frame = frame(3, width=64, height=40)
        publish_until(client, {KEYS.frame: sent_frame, KEYS.pose: pose(3, math.pi / 2), KEYS.decision: decision(3)}, fox, topics)

        img = fox.protobuf(KEYS.frame, fox.received(KEYS.frame)[0])
        assert img.format == "jpeg" and img.data == sent_frame.data
        assert cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR).shape == (40, 64, 3)
        tf = fox.protobuf(KEYS.pose, fox.received(KEYS.pose)[0])
        assert (tf.parent_frame_id, tf.child_frame_id, tf.translation.x, tf.translation.y) == ("lawn", "robot", 2.5, -0.75)
        assert (tf.rotation.z, tf.rotation.w) == pytest.approx((math.sin(math.pi / 4), math.cos(math.pi / 4)))
        got = json.loads(fox.received(KEYS.decision)[0])
        jsonschema.validate(got, json.loads(fox.channels[KEYS.decision]["schema"]))
        assert (got["frame"]["seq"], got["action"], got["density"], got["tau"]) == (3, "mow", 4.0, 3.0)
    finally:
        if fox is not None:
            fox.close()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in err
    assert "refused 1 WebSockets from another origin" in err and "'https://evil.example'" in err and "--allow-origin" in err


@pytest.fixture
def bridge(bus):
    options = dataclasses.replace(options_of(parse_args(["--port", "0", "--stats-hz", "5"])), bus=bus)
    with FoxgloveBridge(options) as b:
        assert b.wait_connected(10), "the bridge did not join the bus"
        yield b


def test_bridge_shows_heartbeats_blade_state_and_stats_and_rejects_strangers(bridge, client):
    stats_replies = threading.Event()

    def on_query(query) -> None:
        query.reply(KEYS.density_stats, encode(density_stats()))
        stats_replies.set()

    queryable = client.declare_queryable(KEYS.density_stats, on_query)
    upstream = Upstream(client, services=("density",))
    fox = FoxgloveClient(f"ws://127.0.0.1:{bridge.port}")
    try:
        topics = [KEYS.heartbeat("density"), KEYS.blade_state, KEYS.density_stats, KEYS.decision]
        fox.wait_channels(topics)
        fox.subscribe(topics)
        blade = BladeState(robot_id="mower", on=False, reason="patrol", time_ns=time.time_ns())
        other_robot = Decision(frame=FrameRef(robot_id="twin", camera_id="front", seq=1, capture_ns=1, capture_mono_ns=1),
                               stage="patrol", action="spare", reason="patrol")
        publish_until(client, {KEYS.blade_state: blade, KEYS.decision: other_robot, f"{KEYS.root}/junk/heartbeat": JUNK}, fox,
                      [KEYS.heartbeat("density"), KEYS.blade_state, KEYS.density_stats])
        assert stats_replies.is_set()
        for topic in (KEYS.heartbeat("density"), KEYS.blade_state, KEYS.density_stats):
            schema = json.loads(fox.channels[topic]["schema"])
            for data in fox.received(topic):
                jsonschema.validate(json.loads(data), schema)
        assert json.loads(fox.received(KEYS.blade_state)[0])["reason"] == "patrol"
        assert json.loads(fox.received(KEYS.density_stats)[0])["detail"]["sigma_d"] == 9.1
        assert fox.received(KEYS.decision) == [], "another robot's decision is not shown as this robot's"
        wait_until(lambda: bridge.counters.get("rejected") >= 2, what="the stranger and the junk counted as rejected")
    finally:
        fox.close()
        upstream.close()
        queryable.undeclare()


# -- live: which browser pages may connect (issue 26.5) ------------------------------------------------
def refused_handshake(url: str, origin: str) -> None:
    """A handshake from a page of ``origin`` is answered HTTP 403, and no WebSocket opens."""
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as refused:
        connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10, origin=origin).close()
    assert refused.value.response.status_code == 403
    assert b"--allow-origin" in refused.value.response.body


def test_a_page_of_another_origin_gets_no_handshake(bridge):
    """Any web page may ask a browser to open ws://127.0.0.1:<port> (or the port an SSH tunnel brings
    to a laptop); the page's origin comes along, and only Foxglove's and this machine's are let in."""
    url = f"ws://127.0.0.1:{bridge.port}"
    origins = [
        "https://evil.example",
        f"http://evil.example:{bridge.port}",  # DNS rebinding: the name resolves to 127.0.0.1, the origin stays the page's
        "null",  # a sandboxed frame of any site
        "http://127.0.0.1.evil.example",
        "https://app.foxglove.dev.evil.example",
        "chrome-extension://abcdef",
    ]
    for origin in origins:
        refused_handshake(url, origin)
    assert bridge.counters.get("refused_origin") == len(origins)


@pytest.mark.parametrize(
    "origin",
    [None, "https://app.foxglove.dev", "file://", "http://localhost:3000", "http://127.0.0.1:8080", "HTTPS://App.Foxglove.Dev:443"],
    ids=["no-origin-not-a-browser", "foxglove-web-app", "foxglove-desktop-app", "a-page-of-this-machine", "by-address", "spelt-otherwise"],
)
def test_foxglove_and_this_machines_pages_connect_and_get_the_channels(bridge, origin):
    fox = FoxgloveClient(f"ws://127.0.0.1:{bridge.port}", timeout=10, origin=origin)
    try:
        fox.wait_channels([KEYS.frame, KEYS.pose, KEYS.decision, KEYS.heartbeat("density")], timeout=10)
    finally:
        fox.close()
    assert bridge.counters.get("refused_origin") == 0


def test_allow_origin_lets_a_self_hosted_foxglove_watch_the_camera(bus, client):
    options = options_of(parse_args(["--port", "0", "--stats-hz", "0", "--allow-origin", "https://foxglove.example.org/"]))
    assert options.allow_origins == ("https://foxglove.example.org",)
    with FoxgloveBridge(dataclasses.replace(options, bus=bus)) as bridge:
        assert bridge.wait_connected(10)
        url = f"ws://127.0.0.1:{bridge.port}"
        refused_handshake(url, "https://other.example.org")
        fox = FoxgloveClient(url, timeout=10, origin="https://foxglove.example.org")
        try:
            fox.wait_channels([KEYS.frame])
            fox.subscribe([KEYS.frame])
            publish_until(client, {KEYS.frame: frame(5)}, fox, [KEYS.frame])
        finally:
            fox.close()
    assert fox.protobuf(KEYS.frame, fox.received(KEYS.frame)[0]).data == frame(5).data


def test_the_sdks_own_port_takes_no_plain_websocket(bridge):
    """Behind the gate the SDK's server listens on a loopback port of its own, with TLS under a
    certificate made at start: a browser page that finds that port cannot open it either."""
    inner = bridge._server.port
    assert inner != bridge.port
    with pytest.raises((WebSocketException, OSError)):
        connect(f"ws://127.0.0.1:{inner}", subprotocols=[SUBPROTOCOL], open_timeout=5, origin="https://evil.example").close()
    with pytest.raises(OSError):  # wss:// to a certificate nobody trusts
        connect(f"wss://127.0.0.1:{inner}", subprotocols=[SUBPROTOCOL], open_timeout=5).close()


@pytest.mark.parametrize(
    ("header", "allowed"),
    [
        (None, True), ("https://app.foxglove.dev", True), ("file://", True), ("http://localhost:1234", True),
        ("http://[::1]:1234", True), ("https://evil.example", False), ("null", False), ("not an origin", False),
        ("ftp://127.0.0.1", False), ("http://user@127.0.0.1", False),
    ],
)
def test_origin_policy(header, allowed):
    from services.tools.foxglove.gate import OriginPolicy

    assert OriginPolicy("127.0.0.1").allows([] if header is None else [header]) is allowed


def test_origin_policy_refuses_two_origins_and_names_only_the_served_host():
    from services.tools.foxglove.gate import OriginPolicy

    assert not OriginPolicy("127.0.0.1").allows(["https://app.foxglove.dev", "https://evil.example"])
    exposed = OriginPolicy("192.168.1.5", ["http://laptop.local:3000"])
    assert exposed.allows(["http://192.168.1.5:3000"]) and exposed.allows(["http://laptop.local:3000"])
    assert not exposed.allows(["http://localhost:3000"]) and not exposed.allows(["http://laptop.local:3001"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        pytest.param(["--host", "0.0.0.0"], "no authentication", id="non-loopback-needs-expose"),
        pytest.param(["--allow-origin", "app.foxglove.dev"], "--allow-origin", id="origin-without-scheme"),
        pytest.param(["--allow-origin", "https://x.example/studio"], "no path", id="origin-with-path"),
        pytest.param(["--allow-origin", "ws://x.example"], "--allow-origin", id="origin-ws-scheme"),
        pytest.param(["--port", "70000"], "--port", id="port"),
        pytest.param(["--identity", "mower.observer"], "--credentials", id="identity-without-credentials"),
        pytest.param(["--robot-id", "a/b"], "--robot-id", id="robot-id"),
    ],
)
def test_options_refused_before_anything_opens(argv, message):
    with pytest.raises(FoxgloveArgumentError, match=message):
        options_of(parse_args(argv))


def test_cli_refuses_a_bad_flag_with_exit_2_and_the_fix(capsys):
    """The refusal reaches the user as ``biomow foxglove: ...`` and exit code 2, before the server or signals."""
    from services.tools.foxglove.__main__ import cli

    assert cli(["--port", "70000"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("biomow foxglove: --port must be 0–65535, got 70000") and "Traceback" not in err


def test_expose_allows_a_network_host_and_help_says_there_is_no_authentication():
    assert options_of(parse_args(["--host", "0.0.0.0", "--expose"])).host == "0.0.0.0"
    assert options_of(parse_args([])).host == "127.0.0.1"
    done = biomow("foxglove", "--help")
    assert done.returncode == 0 and "no authentication" in " ".join(done.stdout.split())
    refused = biomow("foxglove", "--host", "0.0.0.0")
    assert refused.returncode == 2 and "--expose" in refused.stderr


def test_a_taken_port_is_a_clear_error(router):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        done = biomow("foxglove", "--connect", router.endpoint, "--port", str(taken.getsockname()[1]))
    assert done.returncode == 1 and "cannot serve Foxglove" in done.stderr and "in use" in done.stderr


def test_bridge_watches_a_secure_bus_as_the_observer(tmp_path):
    """With mutual TLS and the router's ACL, the default identity <robot>.observer may subscribe the
    camera's frames and poses and the density's decisions and rarity maps, and they reach Foxglove:
    the rarity map as JSON, its spared cells over the camera's image, its spots on the lawn."""
    from shared.security import Credentials
    from tests.test_secure_bus import SecureRouter

    creds = Credentials(tmp_path / "creds")
    creds.init_ca()
    creds.init_robot("mower")
    board = SecureRouter(creds, "mower.router")
    camera, density = board.session("mower.camera"), board.session("mower.density")
    fox = None
    try:
        options = options_of(parse_args(["--credentials", str(creds.root), "--connect", board.endpoint, "--port", "0"]))
        assert options.identity == "mower.observer"
        with FoxgloveBridge(options) as bridge:
            assert bridge.wait_connected(10)
            fox = FoxgloveClient(f"ws://127.0.0.1:{bridge.port}")
            topics = [KEYS.frame, KEYS.pose, KEYS.decision, KEYS.rarity, ANNOTATIONS, LAWN_SPOTS]
            fox.wait_channels(topics)
            assert [fox.channels[t]["schemaName"] for t in topics[3:]] == ["biomow.RarityMap", "foxglove.ImageAnnotations", "foxglove.SceneUpdate"]
            fox.subscribe(topics)
            publish_until(camera, {KEYS.frame: frame(1), KEYS.pose: pose(1, 0.5)}, fox, [KEYS.frame, KEYS.pose])
            publish_until(density, {KEYS.decision: decision(1), KEYS.rarity: rarity_map(2)}, fox, [KEYS.decision, *topics[3:]])
            fox.close()
        assert fox.protobuf(KEYS.frame, fox.received(KEYS.frame)[0]).data == frame(1).data
        assert fox.protobuf(KEYS.pose, fox.received(KEYS.pose)[0]).translation.x == pose(1, 0.5).x
        assert json.loads(fox.received(KEYS.decision)[0])["reason"] == "patrol"
        rarity = json.loads(fox.received(KEYS.rarity)[0])
        jsonschema.validate(rarity, json.loads(fox.channels[KEYS.rarity]["schema"]))
        overlay = fox.protobuf(ANNOTATIONS, fox.received(ANNOTATIONS)[0])
        assert overlay.timestamp.seconds * 10**9 + overlay.timestamp.nanos == ref(2).capture_ns
        (x0, y0), (x1, y1) = [(p.x, p.y) for p in overlay.points[0].points][::2]  # frame(1) is 48 x 32
        assert (x0, y0, x1, y1) == pytest.approx((0, 0, 48 / GRID[1], 32 / GRID[0])), "row 0 col 0: the image's top-left"
        (entity,) = fox.protobuf(LAWN_SPOTS, fox.received(LAWN_SPOTS)[0]).entities
        assert entity.frame_id == "lawn" and len(entity.cylinders) == len(rarity_map(2).lawn_spots)
    finally:
        if fox is not None:
            fox.close()
        camera.close()
        density.close()
        board.stop()
