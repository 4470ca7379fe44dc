"""``biomow web``: who may reach the page and who may use its controls (issue 26.4), and its options."""

from __future__ import annotations

import base64

import pytest
import warnings

with warnings.catch_warnings():  # Starlette ≥ 1.x prefers httpx2; httpx still drives its TestClient
    warnings.simplefilter("ignore")

from services.tools.web.access import Access
from services.tools.web.options import WebArgumentError, options_of, parse_args
from services.tools.web.server import WebServer

from tests.web_rig import KEYS, state, page_client, frame, snap_where, density, served, share_in_density, own, log_in  # noqa: F401, F811 (fixtures: state, density, served; served needs density)


# -- who may reach the page, and who may use its controls (issue 26.4) ---------------------------
def test_basic_auth_guards_every_route_and_opens_the_controls(state):
    access = Access.serving(password=("biomow", "correct horse"))
    api = page_client(state, access)
    for path in ("/", "/api/state", "/api/frame", "/api/rarity"):
        got = api.get(path)
        assert got.status_code == 401 and got.headers["www-authenticate"].startswith("Basic")
    wrong = "Basic " + base64.b64encode(b"biomow:wrong").decode()
    assert api.get("/api/state", headers={"authorization": wrong}).status_code == 401
    assert api.post("/api/control/mow", json={}, headers={"authorization": wrong}).status_code == 401
    right = "Basic " + base64.b64encode(b"biomow:correct horse").decode()
    assert api.get("/api/state", headers={"authorization": right}).json()["login"] == {"ok": True, "password": True}
    got = api.post("/api/control/mow", json={}, headers={"authorization": right})
    assert got.status_code == 503 and "gone" in got.json()["message"], "past the login: no density on this bus"
    # the one-time link works without the password, and its cookie is a login too
    assert api.get("/login", params={"token": access.logins.token}, follow_redirects=False).status_code == 303
    assert api.get("/api/state").json()["login"]["ok"] is True


def test_a_rebinding_page_reaches_nothing(served, client):
    """DNS rebinding: evil.example resolves to 127.0.0.1, so the browser sends its Host and Origin to the
    loopback page. Nothing is answered, not even the camera's frame, and the share stays as it was."""
    import httpx

    web, _ = served
    before = share_in_density(client)
    session = log_in(web)  # even the gardener's own browser, logged in, visiting the evil page
    evil = {"host": f"evil.example:{web.port}", "origin": f"http://evil.example:{web.port}", "cookie": f"biomow_session={session}"}
    got = httpx.post(web.url + "api/control/tau-share", json={"share": 0.3}, headers=evil)
    assert got.status_code == 400 and "Host" in got.text
    for path in ("", "api/state", "api/frame", "api/frame?seq=1", "api/rarity", "api/events"):
        assert httpx.get(web.url + path, headers=evil).status_code == 400
    assert share_in_density(client) == before != 0.3
    assert web.access.refusals()["refused_host"] == 7
    # the served address's names, and --allow-host's, are answered (the port is not compared: an SSH tunnel changes it)
    for host in ("127.0.0.1", "localhost", "mower.example", "MOWER.example"):
        assert httpx.get(web.url + "api/state", headers={"host": f"{host}:9999"}).status_code == 200, host


def test_the_controls_need_a_login_on_loopback_watching_does_not(served, client):
    import httpx

    web, links = served
    before = share_in_density(client)
    anonymous = httpx.post(web.url + "api/control/tau-share", json={"share": 0.3}, headers=own(web))
    assert anonymous.status_code == 401 and "login" in anonymous.json()["message"]
    assert "www-authenticate" not in anonymous.headers, "no password to ask for: a browser must not prompt"
    assert share_in_density(client) == before != 0.3
    state = httpx.get(web.url + "api/state")
    assert state.status_code == 200 and state.json()["login"] == {"ok": False, "password": False}
    assert state.json()["bus"]["controls"] is True, "the page may control; this browser has not logged in"

    first = web.login_link
    got = httpx.get(first, follow_redirects=False)
    assert got.status_code == 303
    cookie = got.headers["set-cookie"].lower()
    assert "httponly" in cookie and "samesite=strict" in cookie and "path=/" in cookie and "secure" not in cookie
    assert httpx.get(first, follow_redirects=False).status_code == 403, "a link works once"
    assert links == [web.login_link] and web.login_link != first, "the next link is announced"
    assert httpx.get(web.url + "login", params={"token": "guess"}).status_code == 403
    assert web.access.refusals()["refused_login"] == 2

    session = {"cookie": f"biomow_session={got.cookies['biomow_session']}"}
    assert httpx.get(web.url + "api/state", headers=session).json()["login"]["ok"] is True
    done = httpx.post(web.url + "api/control/tau-share", json={"share": 0.3}, headers=own(web) | session)
    assert done.status_code == 200 and done.json()["ok"], done.json()
    assert share_in_density(client) == 0.3
    assert httpx.post(web.url + "api/control/mow", json={}, headers=own(web) | {"cookie": "biomow_session=forged"}).status_code == 401


@pytest.mark.parametrize(
    "headers",
    [
        {"origin": "http://evil.example"},
        {"origin": "null"},
        {"origin": "https://127.0.0.1:{port}"},
        {"origin": "http://127.0.0.1:1"},
        {"referer": "http://evil.example/garden.html"},
    ],
    ids=["another-site", "opaque-origin", "other-scheme", "other-port", "referer-of-another-site"],
)
def test_a_change_from_another_origin_is_refused_even_logged_in(served, client, headers):
    import httpx

    web, _ = served
    before = share_in_density(client)
    session = {"cookie": f"biomow_session={log_in(web)}", "host": f"127.0.0.1:{web.port}"}
    headers = {k: v.format(port=web.port) for k, v in headers.items()}
    got = httpx.post(web.url + "api/control/tau-share", json={"share": 0.3}, headers=session | headers)
    assert got.status_code == 403 and "not from this page" in got.json()["message"]
    assert share_in_density(client) == before != 0.3 and web.access.refusals()["refused_origin"] == 1
    # the page's own origin, by Origin or by Referer; a script sends neither
    for share, mine in ((0.31, {"origin": f"http://127.0.0.1:{web.port}"}), (0.32, {"referer": f"http://127.0.0.1:{web.port}/"}), (0.33, {})):
        got = httpx.post(web.url + "api/control/tau-share", json={"share": share}, headers=session | mine)
        assert got.status_code == 200 and share_in_density(client) == share, mine


def test_secure_bus_a_local_user_and_a_rebinding_page_cannot_use_the_operators_page(tmp_path):
    """The red team's setting: ``biomow web --credentials`` runs as mower.operator on the secure bus,
    so its controls reach density/control. Neither a page on another site (by DNS rebinding) nor
    another local user without the login link can change the spare share; the gardener with it can."""
    import httpx

    from tests.secure_bus import secure_density
    from tests.test_density_service import Feeder

    with secure_density(tmp_path) as (creds, board):
        watcher = board.session("mower.observer")
        try:
            def share() -> float | None:
                return Feeder(watcher).ask(KEYS.density_stats)[0].detail.tau_share

            options = options_of(parse_args(["--credentials", str(creds.root), "--connect", board.endpoint, "--port", "0"]))
            assert options.role == "operator"
            with WebServer(options) as web:
                assert web.state.wait_connected(10)
                snap_where(web.state, lambda s: s["stage"] is not None, "density stats as the operator")
                url = web.url + "api/control/tau-share"
                before = share()
                rebinding = httpx.post(url, json={"share": 0.4}, headers={"host": "evil.example", "origin": "http://evil.example"})
                assert rebinding.status_code == 400
                local_user = httpx.post(url, json={"share": 0.4}, headers=own(web))
                assert local_user.status_code == 401
                assert share() == before != 0.4
                gardener = httpx.post(url, json={"share": 0.4}, headers=own(web) | {"cookie": f"biomow_session={log_in(web)}"})
                assert gardener.status_code == 200, gardener.json()
                assert share() == 0.4
        finally:
            watcher.close()


def test_host_rule_names_and_addresses():
    from services.tools.web.access import HostRule

    loopback = HostRule("127.0.0.1", ["mower.local"])
    assert all(loopback.allows(n) for n in ("127.0.0.1", "localhost", "::1", "mower.local"))
    assert not any(loopback.allows(n) for n in ("evil.example", "192.168.1.5", "127.0.0.2", "", None))
    # listening on every address: any IP address (an address cannot be rebound, only a name), this machine's name
    wildcard = HostRule("0.0.0.0")
    assert wildcard.allows("192.168.1.5") and wildcard.allows("fe80::1") and wildcard.allows("localhost")
    assert not wildcard.allows("evil.example")
    assert HostRule("192.168.1.5").allows("192.168.1.5") and not HostRule("192.168.1.5").allows("localhost")


@pytest.mark.parametrize(
    "header, name",
    [("127.0.0.1:8080", "127.0.0.1"), ("Mower.Local", "mower.local"), ("[::1]:8080", "::1"), ("", None),
     ("evil.example/x", None), ("a@b", None), ("[::1", None), ("host:port", None)],
)
def test_host_header_parsing(header, name):
    from services.tools.observer import host_name

    assert host_name(header) == name


def test_login_links_work_once_and_sessions_are_bounded():
    from services.tools.web.access import Logins

    announced: list[str] = []
    logins = Logins(announce=announced.append, max_sessions=2)
    first = logins.token
    a = logins.redeem(first)
    assert a and logins.session_ok(a) and logins.redeem(first) is None
    assert announced == [logins.token] and logins.token != first
    b, c = logins.redeem(logins.token), logins.redeem(logins.token)
    assert logins.session_ok(b) and logins.session_ok(c) and not logins.session_ok(a), "the oldest session goes"
    assert logins.redeem("") is None and not logins.session_ok(None) and not logins.session_ok("")


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--host", "0.0.0.0"], "--expose"),
        (["--host", "192.168.1.5", "--expose"], "--password-file"),
        (["--identity", "x"], "--credentials"),
        (["--update-hz", "0"], "--update-hz"),
        (["--robot-id", "a/b"], "--robot-id"),
        (["--certfile", "c.pem"], "--keyfile"),
        (["--allow-host", "http://mower.local"], "--allow-host"),
        (["--allow-host", "mower.local:8080"], "--allow-host"),
    ],
    ids=["network-without-expose", "expose-without-login", "identity-without-dir", "zero-rate", "bad-robot", "cert-without-key",
         "allow-host-url", "allow-host-port"],
)
def test_options_refused_with_the_flag(argv, words):
    with pytest.raises(WebArgumentError, match=words):
        options_of(parse_args(argv))


def test_cli_refuses_a_bad_flag_with_exit_2_and_the_fix(capsys):
    """The refusal reaches the user as ``biomow web: ...`` and exit code 2, before logging or signals."""
    from services.tools.web.__main__ import cli

    assert cli(["--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("biomow web: --host 0.0.0.0 reaches beyond this machine") and "--expose" in err and "Traceback" not in err


def test_password_file_must_be_private_and_long_enough(tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("correct horse\n")
    pw.chmod(0o644)
    with pytest.raises(WebArgumentError, match="chmod 600"):
        options_of(parse_args(["--host", "0.0.0.0", "--expose", "--password-file", str(pw)]))
    pw.chmod(0o600)
    opts = options_of(parse_args(["--host", "0.0.0.0", "--expose", "--password-file", str(pw)]))
    assert opts.login == ("biomow", "correct horse")
    pw.write_text("short")
    with pytest.raises(WebArgumentError, match="8 characters"):
        options_of(parse_args(["--password-file", str(pw)]))


def test_default_identity_is_the_operator_if_its_key_is_there_else_the_observer(tmp_path):
    from shared.security import Credentials

    creds = Credentials(tmp_path / "creds")
    creds.init_ca()
    creds.init_robot("mower")
    opts = options_of(parse_args(["--credentials", str(creds.root)]))
    assert (opts.identity, opts.role) == ("mower.operator", "operator") and opts.bus.tls is not None
    creds.key("mower.operator").unlink()
    opts = options_of(parse_args(["--credentials", str(creds.root)]))
    assert (opts.identity, opts.role) == ("mower.observer", "observer")
    with pytest.raises(WebArgumentError, match="operator or an observer"):
        options_of(parse_args(["--credentials", str(creds.root), "--identity", "mower.density"]))


def test_cli_lists_web():
    from services.cli import COMMANDS

    assert COMMANDS["web"][0] == "services.tools.web.__main__"
