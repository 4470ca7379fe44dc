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
from tests.harness import ServiceThread, wait_matched, wait_until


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


def test_a_secure_router_counts_what_it_refuses_and_says_who(creds, tmp_path):
    """A refused put, query or handshake is silence for the client; the router's heartbeat and stats count it (issue 26)."""
    import signal

    from shared.codec import decode, encode
    from shared.keys import Keys
    from shared.messages import Command, Heartbeat, Stats
    from shared.security import service_bus
    from tests.harness import Collector, service_process

    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    config = tmp_path / "router.json"  # only what a user writes: a dumped model would name the default connect too
    config.write_text(json.dumps({"credentials": str(creds), "bus": {"listen": [endpoint]}}))
    foreign = tmp_path / "foreign"
    assert certs_cli(["init", str(foreign), "--robot", "mower"]) == 0

    def session(root, name: str, timeout: float = 10.0):
        bus = service_bus(root, name, [endpoint])
        bus["tls"]["root_ca"] = str(creds / "ca.pem")  # the robot's CA is public: a stranger trusts it too
        return open_session(BusSettings.model_validate({**bus, "open_timeout_s": timeout}))

    with service_process("router", config) as proc:
        operator = session(creds, "mower.operator", timeout=30)
        observer = session(creds, "mower.observer")
        beats = Collector(operator, Keys().heartbeat("router"), Heartbeat)
        try:
            beats.wait_for(1, timeout=30)
            for _ in range(3):
                observer.put(Keys().decision, b"a forged decision")
            list(observer.get(Keys().density_control, payload=encode(Command(op="reset")), timeout=0.5))
            with pytest.raises(Exception):
                session(foreign, "mower.observer", timeout=0.5)

            def counted(beat: Heartbeat) -> bool:
                c = beat.counters
                return c.get("rejected_acl_put", 0) >= 3 and c.get("rejected_acl_query", 0) >= 1 and c.get("rejected_tls", 0) >= 1

            beat = beats.wait_where(counted, timeout=15)
            assert beat.counters["rejected"] >= 5
            replies = [r.ok for r in operator.get(Keys().stats("router"), timeout=5) if r.ok is not None]
            detail = decode(replies[0].payload.to_bytes(), Stats).detail
            assert detail.service == "router" and detail.secure and detail.counting
            kinds = {(r.identity, r.action, r.key): r.count for r in detail.refused}
            assert kinds[("mower.observer", "Put", Keys().decision)] >= 3
            assert ("mower.observer", "Query", Keys().density_control) in kinds
            assert any("certificate" in reason for reason in detail.tls_refusals)
        finally:
            observer.close()
            operator.close()
        proc.signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
        assert "is unauthorized" not in proc.output()  # counted and summarised, not passed through line by line


@pytest.mark.parametrize("line, expected", [
    ("\x1b[2m2026-12-18T11:10:35Z\x1b[0m TRACE rx-1 ThreadId(09) zenoh::net::routing::interceptor::access_control: fb54 on "
     "Interface(lo)+CertCommonName(mower.observer)+Transport(Tls)+fb54 is unauthorized to Put (ingress) on biomow/mower/density/decision",
     ("mower.observer", "Put", "biomow/mower/density/decision", "ingress", "rejected_acl_put")),
    ("2026-12-18T11:10:35Z TRACE rx-1 zenoh::net::routing::interceptor::access_control: ab on Username(anna)+ab is "
     "unauthorized to Declare Subscriber (ingress) on biomow/mower/**",
     ("anna", "Declare Subscriber", "biomow/mower/**", "ingress", "rejected_acl_declare_subscriber")),
    ("2026-12-18T11:11:26Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: invalid peer certificate: BadSignature. Hint: increase the system open file limit.",
     ("?", "tls", "invalid peer certificate: BadSignature", "tls", "rejected_tls")),
    ("2026-12-18T11:11:26Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: Unable to connect to tls/127.0.0.1:47735!", None),
    ("\x1b[2m2026-12-23T21:41:22.804658Z\x1b[0m \x1b[35mTRACE\x1b[0m rx-1 ThreadId(09) \x1b[2mzenoh::net::routing::interceptor::"
     "access_control\x1b[0m\x1b[2m:\x1b[0m Using cached result: 1e469999be8022d39ee7b9cadf741eb5 is unauthorized to Put (ingress) "
     "on biomow/mower/density/decision",
     ("1e469999be8022d39ee7b9cadf741eb5", "Put", "biomow/mower/density/decision", "ingress", "rejected_acl_put")),
    ("2026-12-23T21:41:22Z TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control: Using cached result: "
     "1e46 is unauthorized to Liveliness Token (ingress) on biomow/mower/density/alive",
     ("1e46", "Liveliness Token", "biomow/mower/density/alive", "ingress", "rejected_acl_liveliness_token")),
    ("2026-12-23T21:41:22Z DEBUG rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control: ab on "
     "Interface(lo)+CertCommonName(mower.observer)+ab has an authorization error to Query (ingress) on biomow/mower/x: no rule",
     ("mower.observer", "Query", "biomow/mower/x", "ingress", "rejected_acl_query")),
    ("2026-12-23T21:41:22Z TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control: ab on "
     "Interface(lo)+CertCommonName(mower.density)+ab is authorized to Put (ingress) on biomow/mower/density/decision", None),
    ("2026-12-23T21:41:22Z TRACE rx-0 ThreadId(08) zenoh::net::routing::interceptor::access_control: Using cached result: "
     "ab is authorized to Put (egress) on biomow/mower/density/decision", None),
    ("2026-12-23T21:41:22Z TRACE rx-1 ThreadId(09) zenoh::net::routing::interceptor::access_control: ACL (ingress): caching "
     "permissions for `biomow/mower/density/decision` ...", None),
], ids=["acl-cert", "acl-username", "tls-accept", "other-warning", "cached-ansi", "cached-token", "authorization-error",
        "authorized", "cached-authorized", "caching"])
def test_zenoh_log_lines_are_read_as_refusals(line, expected):
    from services.router.refusals import parse

    found = parse(line)
    if expected is None:
        assert found is None
    else:
        refusal, flow = found
        assert (refusal.identity, refusal.action, refusal.key, flow, refusal.counter) == expected


def test_a_refused_client_is_counted_once_per_put_and_an_allowed_one_not_at_all(creds, tmp_path):
    """N refused puts count N (cached and uncached, as zenoh logs them); an allowed service's session adds no refusal."""
    from shared.keys import Keys
    from shared.messages import Heartbeat
    from shared.security import service_bus
    from tests.harness import Collector, service_process

    published, put = 30, 20  # a declared publisher's puts (zenoh logs the cached verdict) and session puts (uncached)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    config = tmp_path / "router.json"
    config.write_text(json.dumps({"credentials": str(creds), "bus": {"listen": [endpoint]}}))
    keys = Keys()

    def session(name: str, timeout: float = 10.0):
        return open_session(BusSettings.model_validate({**service_bus(creds, name, [endpoint]), "open_timeout_s": timeout}))

    with service_process("router", config) as proc:
        operator = session("mower.operator", timeout=30)
        beats = Collector(operator, keys.heartbeat("router"), Heartbeat)
        decisions = Collector(operator, keys.decision)  # a publisher sends only while a subscriber matches
        try:
            beats.wait_for(1, timeout=30)
            density = session("mower.density")  # an allowed service, declaring what density declares
            try:
                pub = wait_matched(density.declare_publisher(keys.decision))
                beat_pub = density.declare_publisher(keys.heartbeat("density"))
                token = density.liveliness().declare_token(keys.alive("density"))
                stats = density.declare_queryable(keys.stats("density"), lambda q: q.reply(q.key_expr, b"{}"))
                embeddings = density.declare_subscriber(keys.embedding, lambda s: None)
                for _ in range(5):
                    pub.put(b"an allowed decision")
                    beat_pub.put(b"a heartbeat")
                wait_until(lambda: len(decisions.raw) == 5, timeout=10, what="the allowed decisions")
                for entity in (embeddings, stats, token, beat_pub, pub):
                    entity.undeclare()
            finally:
                density.close()
            observer = session("mower.observer")
            try:
                forged = wait_matched(observer.declare_publisher(keys.decision))
                for _ in range(published):
                    forged.put(b"a forged decision")
                for _ in range(put):
                    observer.put(keys.decision, b"a forged decision")
                # refused after the puts on the same link: once it is counted, every put before it is
                list(observer.get(keys.density_control, timeout=0.5))
                beat = beats.wait_where(lambda b: b.counters.get("rejected_acl_query", 0) >= 1, timeout=15)
            finally:
                observer.close()
            counted = {name: n for name, n in beat.counters.items() if name.startswith(("rejected", "filtered"))}
            assert counted == {"rejected": published + put + 1, "rejected_acl_put": published + put, "rejected_acl_query": 1}, json.dumps(counted)
            assert len(decisions.raw) == 5, "no forged decision reached the subscriber"
        finally:
            operator.close()
        output = stopped_quietly(proc)


def stopped_quietly(proc) -> str:
    """Stop a router process with SIGTERM and return its output, checked: a clean exit, no access-control or trace line."""
    import signal

    proc.signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    output = proc.output()
    assert "is authorized" not in output and "access_control" not in output, output[-2000:]
    assert not any(level in output for level in (" TRACE ", " DEBUG ")), output[-2000:]
    return output


ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
OBSERVER_ZID = "1e469999be8022d39ee7b9cadf741eb5"
OBSERVER = f"{OBSERVER_ZID} on Interface(lo)+CertCommonName(mower.observer)+Transport(Tls)+{OBSERVER_ZID}"
DECISION = "biomow/mower/density/decision"


def acl_line(msg: str, thread: str = "rx-1 ThreadId(09)", level: str = "TRACE") -> str:
    return f"2026-12-23T21:41:22.804412Z {level} {thread} {ACL_TARGET}: {msg}"


def caching(flow: str, key: str, allowed: set[str], face: str = OBSERVER, thread: str = "rx-1 ThreadId(09)") -> list[str]:
    """zenoh 1.10 caching a key's permissions for a face: its nine verdicts, as the router logged them for the observer."""
    from services.router.refusals import CACHE_ORDER

    head = acl_line(f"ACL ({flow}): caching permissions for `{key}` ...", thread)
    return [head] + [acl_line(f"{face} is {'authorized' if action in allowed else 'unauthorized'} to {action} ({flow}) on {key}", thread)
                     for action in CACHE_ORDER]


def observer_publishes(n: int) -> list[str]:
    """The observer declaring a publisher on the decision key and putting ``n`` times (what zenoh logged)."""
    ingress = caching("ingress", DECISION, {"Declare/Undeclare Subscriber", "Liveliness Query", "Declare Liveliness Subscriber"})
    egress = caching("egress", DECISION, {"Query", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
                                          "Declare/Undeclare Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber"})
    put = acl_line(f"Using cached result: {OBSERVER_ZID} is unauthorized to Put (ingress) on {DECISION}")
    return ingress + egress + [put] * n


def read_all(lines: list[str]) -> list[tuple]:
    from services.router.refusals import ZenohLog

    reader = ZenohLog()
    return [(r.refusal.identity, r.refusal.action, r.refusal.key, r.flow) for r in map(reader.read, lines) if r.refusal is not None]


def test_a_caching_sequence_is_no_refusal_and_each_cached_verdict_is_one():
    """zenoh evaluates every action when a face declares a key (not a refusal); each put after it is logged as a cached verdict."""
    assert read_all(observer_publishes(50)) == [("mower.observer", "Put", DECISION, "ingress")] * 50


def test_a_refusal_on_another_thread_amid_a_caching_sequence_is_counted():
    lines = observer_publishes(0)
    other = acl_line(f"{OBSERVER} is unauthorized to Put (ingress) on {DECISION}", thread="rx-0 ThreadId(08)")
    assert read_all(lines[:4] + [other] + lines[4:]) == [("mower.observer", "Put", DECISION, "ingress")]


def test_a_refusal_right_after_a_caching_sequence_is_counted():
    """The sequence ends with its ninth verdict: the same face's next uncached verdict on that key is a message's."""
    again = acl_line(f"{OBSERVER} is unauthorized to Declare Liveliness Subscriber (ingress) on {DECISION}")
    assert read_all(caching("ingress", DECISION, set()) + [again]) == [("mower.observer", "Declare Liveliness Subscriber", DECISION, "ingress")]


class PipedTap:
    """A RefusalTap on pipes of its own (not fd 1): lines in, what it writes on out."""

    def __init__(self) -> None:
        import os

        from services.router.refusals import RefusalTap
        from shared.metrics import Counters

        self._in_read, self._in_write = os.pipe()
        self._out_read, self._out_write = os.pipe()
        self.tap = RefusalTap(self._out_write, self._in_read)
        self.counters = Counters()
        self.tap.attach(self.counters)

    def run(self, lines: list[str]) -> str:
        """Feed ``lines`` (the tap reads them meanwhile), close, and return everything it wrote on (a few kB: the pipe holds it)."""
        import os

        data = memoryview("".join(line + "\n" for line in lines).encode())
        while data:
            data = data[os.write(self._in_write, data):]
        os.close(self._in_write)
        self.tap.join(10)
        os.close(self._out_write)
        out = b"".join(iter(lambda: os.read(self._out_read, 65536), b""))
        os.close(self._in_read)
        os.close(self._out_read)
        return out.decode()


def test_the_tap_writes_on_only_warnings_errors_and_what_is_not_zenohs():
    """Authorized-put trace lines (thousands a minute on a mowing robot) and the refusals it counts never reach the log."""
    warning = "2026-12-23T21:41:26Z  WARN ThreadId(01) zenoh::net::runtime::orchestrator: Unable to connect to tls/127.0.0.1:1!"
    error = "2026-12-23T21:41:27Z ERROR rx-0 ThreadId(08) zenoh::net::routing::hat::broker::token: Unknown token id=1"
    density = OBSERVER.replace("mower.observer", "mower.density")
    authorized = [acl_line(f"{density} is authorized to Put (ingress) on {DECISION}"),
                  acl_line(f"Using cached result: ab is authorized to Put (ingress) on {DECISION}"),
                  acl_line(f"{density} is authorized to Put (egress) on {DECISION}"),
                  "2026-12-23T21:41:11Z DEBUG ThreadId(01) zenoh::net::routing::interceptor::access_control: Access control is enabled"]
    piped = PipedTap()
    out = piped.run(authorized * 100 + [warning] + observer_publishes(7) + [error, "a line of our own"])
    assert out.splitlines() == [warning, error, "a line of our own"]
    assert piped.counters.get("rejected_acl_put") == 7 and piped.counters.get("rejected") == 7
    assert piped.counters.get("filtered_acl") == 0


def test_the_tap_writes_on_a_bounded_number_of_lines_per_summary():
    from services.router.refusals import PASS_PER_SUMMARY

    warnings = [f"2026-12-23T21:41:26Z  WARN ThreadId(01) zenoh::net::runtime: warning {i}" for i in range(PASS_PER_SUMMARY + 300)]
    piped = PipedTap()
    out = piped.run(warnings)
    assert out.splitlines() == warnings[:PASS_PER_SUMMARY]
    assert piped.counters.get("log_suppressed") == 300


def test_the_routers_log_is_bounded_on_disk():
    """supervisord keeps 3 × 5 MB of the router's log at most (its default: 11 × 50 MB); systemd rate-limits it into the journal."""
    import configparser

    from supervisor.datatypes import byte_size

    from tests.harness import REPO

    conf = configparser.RawConfigParser()
    conf.read([REPO / "deploy" / "supervisord.conf", REPO / "deploy" / "supervisord-bridge.conf"])
    programs = [conf[s] for s in conf.sections() if s.startswith("program:")]
    assert len(programs) >= 7  # every service, the router and the bridge
    for program in programs:  # every program's log, not the router's alone
        kept = byte_size(program["stdout_logfile_maxbytes"]) * (1 + int(program["stdout_logfile_backups"]))
        assert 0 < kept <= 20 * 1024 * 1024 and program["redirect_stderr"] == "true"
    unit = (REPO / "deploy" / "systemd" / "biomow-router.service").read_text()
    assert "\nLogRateLimitIntervalSec=" in unit and "\nLogRateLimitBurst=" in unit
