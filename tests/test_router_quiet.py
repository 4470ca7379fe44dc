"""Logs fit a robot (issue 35.3): a normal run's traffic is no refusal and writes no trace line; a
refusal that remains is explained on the page (who, what, what to do); every log is bounded."""

from __future__ import annotations

import configparser
import json

import pytest

from services.tools.certs.__main__ import cli as certs_cli
from services.tools.web.refusals import explain
from shared.bus import BusSettings, free_tcp_port, open_session
from shared.details import RouterRefusal
from shared.keys import Keys
from shared.messages import Heartbeat
from tests.harness import REPO, Collector, service_process, wait_matched, wait_until
from tests.test_router import PipedTap, stopped_quietly

KEYS = Keys()


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    root = tmp_path_factory.mktemp("creds") / "c"
    assert certs_cli(["init", str(root), "--robot", "mower"]) == 0
    return root


def test_the_cameras_frames_and_the_operators_watching_are_no_refusal(creds, tmp_path):
    """`biomow up` + `biomow web` logged "refused mower.camera Query camera/frame" and "mower.operator Put camera/frame":
    zenoh evaluating every action on a key a face declares, not a message refused. The camera publishing frames,
    beating and serving its stats, and the operator watching everything and asking the density's stats as the page
    does, count nothing; a real refusal after them counts exactly one, and the page explains it."""
    from services.tools.web.state import BusState
    from shared.security import service_bus

    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    config = tmp_path / "router.json"
    config.write_text(json.dumps({"credentials": str(creds), "bus": {"listen": [endpoint]}}))

    def bus(name: str, timeout: float = 10.0) -> BusSettings:
        return BusSettings.model_validate({**service_bus(creds, name, [endpoint]), "open_timeout_s": timeout})

    with service_process("router", config) as proc:
        operator = open_session(bus("mower.operator", timeout=30))
        beats = Collector(operator, KEYS.heartbeat("router"), Heartbeat)
        frames = Collector(operator, KEYS.frame)
        watching = operator.liveliness().declare_subscriber(f"{KEYS.root}/*/alive", lambda s: None)
        try:
            beats.wait_for(1, timeout=30)
            camera = open_session(bus("mower.camera"))
            try:
                pub = wait_matched(camera.declare_publisher(KEYS.frame))
                beat = camera.declare_publisher(KEYS.heartbeat("camera"))
                token = camera.liveliness().declare_token(KEYS.alive("camera"))
                stats = camera.declare_queryable(KEYS.stats("camera"), lambda q: q.reply(q.key_expr, b"{}"))
                for _ in range(20):
                    pub.put(b"a frame")
                    beat.put(b"a heartbeat")
                wait_until(lambda: len(frames.raw) == 20, timeout=10, what="the camera's frames at the operator")
                list(operator.get(KEYS.density_stats, timeout=0.3))  # as the page asks, with no density there
                list(operator.get(KEYS.stats("camera"), timeout=2))
                for entity in (stats, token, beat, pub):
                    entity.undeclare()
            finally:
                camera.close()
            with BusState(bus("mower.operator"), role="operator", identity="mower.operator", stats_period_s=0.2) as page:
                observer = open_session(bus("mower.observer"))
                try:  # the one real refusal: a watcher asking the density to end the patrol
                    list(observer.get(KEYS.density_control, timeout=0.5))
                    last = beats.wait_where(lambda b: b.counters.get("rejected", 0) >= 1, timeout=15)
                finally:
                    observer.close()
                counted = {name: n for name, n in last.counters.items() if name.startswith("rejected")}
                assert counted == {"rejected": 1, "rejected_acl_query": 1}, json.dumps(counted)
                wait_until(lambda: page.snapshot()["refusals"], timeout=15, what="the page asking the router what it refused")
                shown = page.snapshot()["refusals"]
            assert [(r["who"], r["what"], r["count"]) for r in shown] == [("mower.observer", f"Query on {KEYS.density_control}", 1)]
            assert "watching as mower.observer" in shown[0]["todo"] and "unaffected" in shown[0]["todo"]
        finally:
            watching.undeclare()
            operator.close()
        output = stopped_quietly(proc)
    assert "mower.camera" not in output and "mower.operator" not in output


@pytest.mark.parametrize("identity, action, key, who, words", [
    ("mower.observer", "Put", "biomow/mower/density/decision", "mower.observer", ["watching as mower.observer", "unaffected"]),
    ("mower.camera", "Put", "biomow/mower/density/decision", "mower.camera", ["biomow program", "Recreate the credentials"]),
    ("other.density", "Put", "biomow/mower/density/decision", "other.density", ["not one of mower's identities"]),
    ("?", "tls", "invalid peer certificate: BadSignature", "a program without this robot's certificate",
     ["TLS handshake (invalid peer certificate: BadSignature)", "nothing reached the bus"]),
], ids=["watcher", "own-service", "another-robot", "tls"])
def test_a_refusal_says_who_what_and_what_to_do(identity, action, key, who, words):
    shown = explain(RouterRefusal(identity=identity, action=action, key=key, count=3), "mower")
    assert shown["who"] == who and shown["count"] == 3
    assert action == "tls" or shown["what"] == f"{action} on {key}"
    for word in words:
        assert word in shown["what"] + " " + shown["todo"]


def test_the_page_lists_the_routers_refusals_as_text():
    """Identities come from certificates: the page writes them with textContent, never as markup."""
    html = (REPO / "services" / "tools" / "web" / "static" / "index.html").read_text()
    assert '<ul id="refusals"' in html and "renderRefusals(busUp ? s.refusals : null" in html
    body = html[html.index("function renderRefusals"):html.index("const pct")]
    assert "innerHTML" not in body and "textContent" in body


UNITS = sorted((REPO / "deploy" / "systemd").glob("biomow-*.service"))


@pytest.mark.parametrize("unit", UNITS, ids=[u.stem for u in UNITS])
def test_every_units_log_is_rate_limited_into_the_journal(unit):
    lines = unit.read_text().splitlines()
    assert "LogRateLimitIntervalSec=10s" in lines and "LogRateLimitBurst=500" in lines, unit.name


def test_the_journal_is_bounded_by_size_and_count_and_installed_by_the_guide():
    """journald keeps the units' logs: the shipped drop-in bounds it; robot-guide.md's install step copies it."""
    def byte_size(text: str) -> int:  # journald's sizes: 64M, 8M, 1G
        return int(text[:-1]) * 1024 ** "KMG".index(text[-1].upper()) * 1024

    conf = configparser.RawConfigParser()
    conf.optionxform = str
    conf.read(REPO / "deploy" / "systemd" / "journald-biomow.conf")
    journal = conf["Journal"]
    assert 0 < byte_size(journal["SystemMaxFileSize"]) * int(journal["SystemMaxFiles"]) <= 200 * 1024**2
    assert byte_size(journal["SystemMaxUse"]) <= 200 * 1024**2
    guide = (REPO / "docs" / "robot-guide.md").read_text()
    assert "deploy/systemd/journald-biomow.conf /etc/systemd/journald.conf.d/" in guide


def test_up_says_when_an_inherited_rust_log_opens_zenohs_log():
    from services.tools.up.__main__ import rust_log_note

    assert rust_log_note({}) is None and rust_log_note({"RUST_LOG": ""}) is None
    note = rust_log_note({"RUST_LOG": "trace"})
    assert note.startswith("RUST_LOG=trace is set") and "3 x 5 MB" in note and "unset it" in note


def test_the_router_writes_zenohs_warnings_without_terminal_colours():
    """zenoh colours its log even into a pipe; router.log is a file: the warning is kept, its escape codes not."""
    warning = ("\x1b[2m2026-12-24T01:10:58.766382Z\x1b[0m \x1b[33m WARN\x1b[0m net-0 ThreadId(03) "
               "\x1b[2mzenoh::net::routing::dispatcher::queries\x1b[0m\x1b[2m:\x1b[0m Didn't receive final reply: Timeout(1s)!")
    out = PipedTap().run([warning])
    assert out == ("2026-12-24T01:10:58.766382Z  WARN net-0 ThreadId(03) zenoh::net::routing::dispatcher::queries: "
                   "Didn't receive final reply: Timeout(1s)!\n")


def test_supervisords_own_log_is_bounded_as_its_programs_are():
    from supervisor.datatypes import byte_size

    conf = configparser.RawConfigParser()
    conf.read(REPO / "deploy" / "supervisord.conf")
    main = conf["supervisord"]
    assert 0 < byte_size(main["logfile_maxbytes"]) * (1 + int(main["logfile_backups"])) <= 20 * 1024**2
