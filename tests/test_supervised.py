"""The robot's process set under supervisord (`biomow up`, secure by default, the shipped configs): spots, then SIGKILL one service at a time.

With the shipped configs the density spares spots: a mow-stage decision carries the rarity map's
spots, placed on the lawn through the synthetic camera's own model (camera/model), and the
blade lifts over one (``blade/state`` reason ``spot``). Density killed mid-mowing → blades off at once, supervisord restarts it, it reloads its bank and
decisions resume in the mow stage; the embedder likewise; a killed actuator's successor starts
with the relay off.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shared.bus import BusSettings, free_tcp_port, open_session
from shared.keys import Keys
from shared.security import service_bus
from shared.launcher import START_ORDER
from shared.messages import BladeState, Decision
from tests.harness import REPO, Collector, wait_until

pytestmark = pytest.mark.process
KEYS = Keys()
LOST = {"deadman", "liveliness", "heartbeat"}
DEADMAN_S = 0.5


def shipped_configs(folder: Path, relay_log: Path) -> tuple[Path, dict[str, str]]:
    """A copy of configs/ as shipped, and the few overrides a test run needs, as environment variables `biomow up` passes on.

    A short patrol, the relay's switches logged, and room for a loaded 2-core machine running
    eight processes (decisions up to 1 s old, heartbeats 1 s, no off→on hold).
    """
    shutil.copytree(REPO / "configs", folder)
    return folder, {
        "BIOMOW_DENSITY__PATROL__SWITCH_AFTER_N": "20", "BIOMOW_DENSITY__SNAPSHOT_EVERY_S": "1",
        "BIOMOW_ACTUATOR__RELAY__LOG_FILE": str(relay_log), "BIOMOW_ACTUATOR__SAFETY__DEADMAN_S": str(DEADMAN_S),
        "BIOMOW_ACTUATOR__SAFETY__MAX_AGE_S": "1.0", "BIOMOW_ACTUATOR__SAFETY__HEARTBEAT_TIMEOUT_S": "1.0",
        "BIOMOW_ACTUATOR__SAFETY__MIN_OFF_S": "0.0", "BIOMOW_RECORDER__FLUSH_INTERVAL_S": "0.5",
    }


def supervisor_pid(env: dict[str, str], program: str) -> int:
    out = subprocess.run(
        [str(Path(sys.executable).parent / "supervisorctl"), "-c", str(REPO / "deploy" / "supervisord.conf"), "pid", program],
        env=env, capture_output=True, text=True, timeout=30,
    )
    return int(out.stdout.strip())


@pytest.fixture
def robot(tmp_path):
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    relay_log = tmp_path / "relay.log"
    configs, overrides = shipped_configs(tmp_path / "configs", relay_log)
    run_dir = tmp_path / "run"
    up = subprocess.Popen(
        [sys.executable, "-m", "services.tools.up", "--configs", str(configs), "--run-dir", str(run_dir), "--endpoint", endpoint],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, **overrides},
    )
    # `biomow up` creates the credentials on first run; the test watches as the robot's observer.
    observer = run_dir / "credentials" / "mower.observer.pem"
    wait_until(observer.exists, timeout=60, what="biomow up to create the credentials")
    bus = BusSettings.model_validate({**service_bus(run_dir / "credentials", "mower.observer", [endpoint]), "open_timeout_s": 60})
    session = open_session(bus)
    env = {**os.environ, "BIOMOW_RUN": str(run_dir), "BIOMOW_PYTHON": sys.executable, "BIOMOW_ROOT": str(REPO), "BIOMOW_CONFIGS": str(configs)}
    children: list[int] = []
    try:
        yield session, env, relay_log, children
    finally:
        session.close()
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()
            subprocess.run(["pkill", "-f", str(configs)], check=False)
            raise
    leftovers = [pid for pid in children if _running(pid)]
    assert not leftovers, f"SIGTERM to biomow up left programs running: {leftovers}"


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/status").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text()


def test_sigkill_each_service_under_supervision(robot):
    session, env, relay_log, children = robot
    decisions = Collector(session, KEYS.decision, Decision)
    states = Collector(session, KEYS.blade_state, BladeState)
    decisions.wait_where(lambda d: d.stage == "mow", timeout=120)
    spotted = decisions.wait_where(lambda d: d.stage == "mow" and d.spots is not None and len(d.spots) > 0, timeout=180)
    assert spotted.lawn_spots is not None and len(spotted.lawn_spots) == len(spotted.spots)  # placed by the camera's pose
    lifted = states.wait_where(lambda s: not s.on and s.reason == "spot", timeout=180)  # the disc over a spot, the rest mown
    assert lifted.pose_seq is not None

    for program in ("density", "embedder"):
        pid = supervisor_pid(env, program)
        os.kill(pid, signal.SIGKILL)
        killed_ns, killed_at = time.time_ns(), time.monotonic()
        states.wait_where(lambda s: not s.on and s.reason in LOST and s.time_ns > killed_ns, timeout=10)
        # deadman plus slack for a loaded 2-core CI machine running eight processes
        assert time.monotonic() - killed_at < DEADMAN_S + 2.5, f"blade not off soon enough after killing {program}"
        wait_until(lambda: supervisor_pid(env, program) not in (0, pid), timeout=30, interval=0.3, what=f"{program} restarted")
        resumed = decisions.wait_where(lambda d: d.stage == "mow" and d.frame.capture_ns > killed_ns, timeout=90)
        assert resumed.tau is not None  # the restarted density kept its calibrated bank: no new patrol

    children += [supervisor_pid(env, p) for p in START_ORDER if p != "actuator"]
    pid = supervisor_pid(env, "actuator")
    os.kill(pid, signal.SIGKILL)
    killed_ns, killed_mono = time.time_ns(), time.monotonic_ns()
    wait_until(lambda: supervisor_pid(env, "actuator") not in (0, pid), timeout=30, interval=0.3, what="actuator restarted")
    first = states.wait_where(lambda s: s.time_ns > killed_ns, timeout=30)
    assert not first.on

    def after_kill() -> list[str]:
        switches = [line.split() for line in relay_log.read_text().splitlines()]
        return [state for t, state in switches if int(t) > killed_mono]

    # The old loop writes "off" if the relay was on; the new actuator writes "off" when it opens
    # the relay. Either way the first switch after the kill is off.
    wait_until(lambda: bool(after_kill()), timeout=30, what="a relay switch after the kill")
    assert after_kill()[0] == "off"
    children.append(supervisor_pid(env, "actuator"))
