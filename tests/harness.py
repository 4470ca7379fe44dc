"""Test harness: real zenoh sessions on loopback, services in threads or subprocesses.

Everything synchronises on events with timeouts; nothing sleeps to "let things settle".
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from shared.bus import BusSettings, free_tcp_port, open_session
from shared.codec import DecodeError, decode
from shared.launcher import ProcessGroup
from shared.messages import Message

REPO = Path(__file__).resolve().parent.parent


def wait_until(predicate: Callable[[], bool], timeout: float = 10.0, interval: float = 0.01, what: str = "condition") -> None:
    """Poll ``predicate`` until true; fail the test with ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def wait_matched(publisher: zenoh.Publisher, timeout: float = 10.0) -> zenoh.Publisher:
    """Block until ``publisher`` has at least one matching subscriber."""
    wait_until(lambda: publisher.matching_status.matching, timeout, what="a matching subscriber")
    return publisher


class Router:
    """An in-process zenoh router on an ephemeral loopback port."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session: zenoh.Session | None = None

    def start(self) -> Router:
        self.session = open_session(BusSettings(mode="router", listen=[self.endpoint], connect=[]))
        return self

    def stop(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def client_settings(self) -> BusSettings:
        return BusSettings(mode="client", connect=[self.endpoint], open_timeout_s=10)


class Collector:
    """Subscribes a key and keeps what arrives, decoded; ``wait_for(n)`` blocks until n arrived."""

    def __init__(self, session: zenoh.Session, key: str, expected: type[Message] | None = None) -> None:
        self.messages: list[Any] = []
        self.raw: list[tuple[str, bytes]] = []
        self.errors: list[DecodeError] = []
        self._cond = threading.Condition()
        self._expected = expected
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._cond:
            self.raw.append((str(sample.key_expr), payload))
            try:
                self.messages.append(decode(payload, self._expected))
            except DecodeError as exc:
                self.errors.append(exc)
            self._cond.notify_all()

    def wait_for(self, n: int, timeout: float = 10.0) -> list[Any]:
        with self._cond:
            if not self._cond.wait_for(lambda: len(self.messages) >= n, timeout):
                raise AssertionError(f"got {len(self.messages)} of {n} messages within {timeout} s")
            return list(self.messages)

    def wait_where(self, predicate: Callable[[Any], bool], timeout: float = 10.0) -> Any:
        with self._cond:
            found: list[Any] = []

            def check() -> bool:
                found[:] = [m for m in self.messages if predicate(m)]
                return bool(found)

            if not self._cond.wait_for(check, timeout):
                raise AssertionError(f"no matching message within {timeout} s (got {len(self.messages)})")
            return found[0]

    def close(self) -> None:
        self._sub.undeclare()


class ServiceThread:
    """Runs a service ``main(settings, stop)`` in a thread of this process."""

    def __init__(self, main: Callable[..., Any], settings: Any) -> None:
        self.stop = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(main, settings), daemon=True)

    def _run(self, main: Callable[..., Any], settings: Any) -> None:
        try:
            self.result = main(settings, self.stop)
        except BaseException as exc:  # surfaced by join()
            self.error = exc

    def start(self) -> ServiceThread:
        self._thread.start()
        return self

    def join(self, timeout: float = 5.0) -> Any:
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise AssertionError(f"service thread still running after {timeout} s")
        if self.error is not None:
            raise self.error
        return self.result

    def shutdown(self, timeout: float = 5.0) -> Any:
        self.stop.set()
        return self.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()


class ServiceProcess:
    """A real service subprocess, ``python -m services.<name> --config FILE``, its output captured.

    Started by the launcher the demo uses (its bus and robot id come from the config file);
    ``close`` SIGKILLs it if it still runs.
    """

    def __init__(self, name: str, config: Path | None = None, args: list[str] | None = None, env: dict[str, str] | None = None) -> None:
        self._group = ProcessGroup(endpoint=None, robot_id=None)
        config_args = ["--config", str(config)] if config is not None else []
        self.proc = self._group.start(name, *config_args, *(args or []), env=env, capture=True)

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def output(self) -> str:
        if self.proc.poll() is None:
            return "<still running>"
        return self.proc.stdout.read() if self.proc.stdout else ""

    def close(self) -> None:
        self._group.stop(signum=signal.SIGKILL)


@contextmanager
def service_process(name: str, config: Path | None = None, **kwargs: Any):
    proc = ServiceProcess(name, config, **kwargs)
    try:
        yield proc
    finally:
        proc.close()


def write_config(path: Path, settings: Any) -> Path:
    """Write a settings model as a JSON config file."""
    path.write_text(settings.model_dump_json(indent=2))
    return path


class Upstream:
    """Plays the density and embedder on a real session: liveliness tokens, heartbeats, decisions.

    Used to drive the actuator through every fail-safe condition without the CNN.
    """

    def __init__(self, session: zenoh.Session, robot_id: str = "mower", services: tuple[str, ...] = ("density", "embedder")) -> None:
        from shared.keys import Keys

        self.session = session
        self.keys = Keys(robot_id)
        self.robot_id = robot_id
        self.tokens = {s: session.liveliness().declare_token(self.keys.alive(s)) for s in services}
        self.beating = {s: True for s in services}
        self.state = "running"
        self._beat_pubs = {s: session.declare_publisher(self.keys.heartbeat(s)) for s in services}
        self._decisions = session.declare_publisher(self.keys.decision)
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat_loop, daemon=True)
        self._thread.start()

    def _beat_loop(self) -> None:
        from shared.codec import encode
        from shared.messages import Heartbeat

        import zenoh

        while not self._stop.wait(0.1):
            for service, pub in self._beat_pubs.items():
                if self.beating[service]:
                    try:
                        pub.put(encode(Heartbeat(service=service, robot_id=self.robot_id, time_ns=time.time_ns(), uptime_s=1.0,
                                                 state=self.state, counters={}, queue_depth=0)))
                    except zenoh.ZError:
                        return  # the test closed the session under us: its upstream has stopped beating

    def decide(self, action: str = "mow", stage: str = "mow", age_s: float = 0.0) -> None:
        from shared.codec import encode
        from shared.messages import Decision, FrameRef

        ref = FrameRef(robot_id=self.robot_id, camera_id="front", seq=self._seq, capture_ns=time.time_ns(),
                       capture_mono_ns=time.monotonic_ns() - int(age_s * 1e9))
        self._seq += 1
        self._decisions.put(encode(Decision(frame=ref, stage=stage, density=2.0, tau=1.0, action=action, reason="test")))

    def raw_decision(self, payload: bytes) -> None:
        self._decisions.put(payload)

    def kill_token(self, service: str) -> None:
        self.tokens.pop(service).undeclare()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for token in self.tokens.values():
            token.undeclare()
