"""``biomow tap``: one decoded line per message, undecodable payloads said as such, --hz rates."""

from __future__ import annotations

import io
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from services.tools.tap.__main__ import describe, main, parse_args
from services.tools.tap.rates import RateTable
from shared.codec import encode
from shared.messages import Frame
from tests.harness import REPO, wait_matched

FRAME = Frame(robot_id="mower", camera_id="c", seq=3, capture_ns=1, capture_mono_ns=1, width=4, height=2, data=b"abc")


def test_describe_lines():
    assert describe("k", encode(FRAME)).startswith("k biomow.Frame v1 ")
    assert "seq=3" in describe("k", encode(FRAME))
    assert "undecodable" in describe("k", b"\xc1")


def test_tap_prints_messages_from_the_bus(router, client):
    out = io.StringIO()
    args = parse_args(["camera/frame", "--connect", router.endpoint, "--count", "3", "--timeout", "20"])
    stop = threading.Event()
    tap = threading.Thread(target=main, args=(args, stop, out))
    tap.start()
    pub = wait_matched(client.declare_publisher("biomow/mower/camera/frame"))
    for seq in range(3):
        pub.put(encode(FRAME.model_copy(update={"seq": seq})))
    tap.join(20)
    lines = out.getvalue().splitlines()
    assert [line.split("seq=")[1].split()[0] for line in lines] == ["0", "1", "2"]


def test_tap_hz_prints_a_rate_line_per_key(router, client):
    """README's ``biomow tap '**' --hz``: every key of the robot, its rate once a second."""
    out = io.StringIO()
    args = parse_args(["**", "--hz", "--connect", router.endpoint, "--timeout", "30"])
    stop = threading.Event()
    tap = threading.Thread(target=main, args=(args, stop, out))
    tap.start()
    pub = wait_matched(client.declare_publisher("biomow/mower/camera/frame"))
    deadline = time.monotonic() + 20
    while "biomow/mower/camera/frame: " not in out.getvalue() and time.monotonic() < deadline:
        pub.put(encode(FRAME))
        time.sleep(0.05)  # a camera's pace, not a wait for the tap
    stop.set()
    tap.join(20)
    line = next(line for line in out.getvalue().splitlines() if line.startswith("biomow/mower/camera/frame: "))
    assert " Hz  min " in line and " ms  std " in line and "n=" in line


def test_rate_table():
    table = RateTable()
    for i in range(11):
        table.add("a", i * 0.1)
    key, rate, lo, hi, std, n = table.rows()[0]
    assert key == "a" and abs(rate - 10) < 1e-6 and n == 11


def test_biomow_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "services.cli", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    for name in ("router", "camera", "tap"):
        assert name in out.stdout
    bad = subprocess.run([sys.executable, "-m", "services.cli", "nope"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown command" in bad.stderr


def test_router_refuses_a_taken_endpoint(router):
    out = subprocess.run(
        [sys.executable, "-m", "services.router", "--listen", router.endpoint], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1 and "taken" in out.stderr


def test_router_with_only_a_listen_endpoint_joins_no_other_router():
    import json

    from services.router.__main__ import RouterSettings, resolve_bus
    from shared.config import load_settings

    alone = resolve_bus(load_settings(RouterSettings, overrides={"bus": {"listen": ["tcp/127.0.0.1:17999"]}})).to_zenoh()
    assert json.loads(alone.get_json("mode")) == "router"
    assert json.loads(alone.get_json("connect/endpoints")) == []
    fleet = {"bus": {"listen": ["tcp/127.0.0.1:17999"], "connect": ["tcp/127.0.0.1:18000"]}}
    joined = resolve_bus(load_settings(RouterSettings, overrides=fleet)).to_zenoh()
    assert json.loads(joined.get_json("connect/endpoints")) == ["tcp/127.0.0.1:18000"]


@pytest.mark.parametrize(
    "args, words",
    [
        pytest.param(["**/$x"], ["'**/$x' is not a key expression", "`$` is only allowed in `$*`"], id="dollar"),
        pytest.param(["camera//frame"], ["'camera//frame' is not a key expression", "empty chunks"], id="empty-chunk"),
        pytest.param(["**", "--robot-id", "a/b"], ["--robot-id", "'a/b'"], id="robot-id"),
        pytest.param(["**", "--connect", "127.0.0.1:7447"], ["--connect", "tcp/127.0.0.1:7447"], id="endpoint"),
        pytest.param(["**", "--timeout", "-1"], ["--timeout must be 0 or more"], id="negative-timeout"),
    ],
)
def test_tap_refuses_bad_arguments_before_opening_the_bus(args, words):
    """Exit 2 with the value and what is wrong; no router is running, so nothing may have been opened."""
    out = subprocess.run([sys.executable, "-m", "services.tools.tap", *args, "--wait-router", "0"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    for word in words:
        assert word in out.stderr
    assert "Traceback" not in out.stderr and "router" not in out.stderr


def test_tap_into_a_closed_pipe_ends_quietly(router, client):
    """`biomow tap | head -1`: the write after the reader left ends tap with exit 0 and a clean stderr."""
    biomow = str(Path(sys.executable).parent / "biomow")
    proc = subprocess.Popen(
        [biomow, "tap", "camera/frame", "--connect", router.endpoint, "--timeout", "60"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    try:
        assert proc.stderr.readline().decode().startswith("# tapping")
        pub = wait_matched(client.declare_publisher("biomow/mower/camera/frame"))
        pub.put(encode(FRAME))
        assert "biomow.Frame" in proc.stdout.readline().decode()
        proc.stdout.close()
        deadline, seq = time.monotonic() + 30, 0
        while time.monotonic() < deadline:
            seq += 1
            pub.put(encode(FRAME.model_copy(update={"seq": seq})))
            try:
                proc.wait(timeout=0.01)
                break
            except subprocess.TimeoutExpired:
                pass
        assert proc.wait(timeout=1) == 0
        assert proc.stderr.read().decode() == ""
    finally:
        proc.kill()
        proc.stderr.close()
