"""`biomow up` runs the secure bus unless told --insecure, and says which."""

from __future__ import annotations

import pytest

from services.tools.up.__main__ import environment, parse_args
from shared.bus import DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER


def test_secure_is_the_default_and_insecure_must_be_asked_for():
    assert parse_args([]).endpoint == DEFAULT_SECURE_ROUTER and not parse_args([]).insecure
    assert parse_args(["--insecure"]).endpoint == DEFAULT_ROUTER


@pytest.mark.parametrize("argv", [["--endpoint", "tcp/127.0.0.1:7447"], ["--insecure", "--credentials", "x"]], ids=["plain-endpoint", "both"])
def test_contradictions_are_refused(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2


def test_the_secure_environment_gives_every_program_its_identity(tmp_path):
    creds = tmp_path / "credentials"
    env = environment(tmp_path, tmp_path, "tls/127.0.0.1:7447", "mower", creds)
    assert (creds / "ca.pem").exists() and oct((creds / "ca.key").stat().st_mode & 0o777) == "0o600"
    assert env["BIOMOW_ROUTER__CREDENTIALS"] == str(creds.resolve())
    for service in ("camera", "embedder", "density", "actuator", "recorder"):
        prefix = f"BIOMOW_{service.upper()}__BUS__"
        assert env[f"{prefix}CONNECT"] == '["tls/127.0.0.1:7447"]'
        assert env[f"{prefix}TLS__CERTIFICATE"].endswith(f"mower.{service}.pem")
    plain = environment(tmp_path, tmp_path, "tcp/127.0.0.1:7447", "mower")
    assert not any("TLS" in key or "CREDENTIALS" in key for key in plain)


def test_systemd_units_run_the_secure_setup(tmp_path):
    """The router unit writes every program's EnvironmentFile; each unit reads its own."""
    import subprocess
    import sys

    from shared.launcher import REPO, START_ORDER

    run = subprocess.run([sys.executable, "-m", "services.tools.certs", "env", str(tmp_path / "creds"), "--out", str(tmp_path / "env")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    units = REPO / "deploy" / "systemd"
    assert "biomow certs env /etc/biomow/credentials" in (units / "biomow-router.service").read_text()
    for program in (*START_ORDER, "bridge"):
        env = tmp_path / "env" / f"{program}.env"
        assert oct(env.stat().st_mode & 0o777) == "0o600"
        assert f"/etc/biomow/credentials/env/{program}.env" in (units / f"biomow-{program}.service").read_text()
        if program != "router":
            lines = dict(line.split("=", 1) for line in env.read_text().splitlines())
            assert lines[f"BIOMOW_{program.upper()}__BUS__CONNECT"] == '["tls/127.0.0.1:7447"]'
            assert lines[f"BIOMOW_{program.upper()}__BUS__TLS__CERTIFICATE"].endswith(f"mower.{program}.pem")


def test_every_program_runs_as_its_own_user_and_owns_only_its_key(tmp_path):
    """One user per program (a compromised embedder cannot read the density's key); ca.key stays root's."""
    import pwd

    from shared.launcher import REPO, START_ORDER
    from shared.security import ensure_credentials, program_users

    units = REPO / "deploy" / "systemd"
    programs = (*START_ORDER, "bridge")  # the bridge's unit is optional, its user and key are not shared
    users = {p: next(line.split("=", 1)[1] for line in (units / f"biomow-{p}.service").read_text().splitlines()
                     if line.startswith("User=")) for p in programs}
    assert len(set(users.values())) == len(programs)
    assert program_users("mower") == {f"mower.{p}": users[p] for p in programs}
    me = pwd.getpwuid(__import__("os").getuid()).pw_name
    creds = ensure_credentials(tmp_path / "c", "mower", owners={name: me for name in program_users("mower")})
    assert oct(creds.root.stat().st_mode & 0o777) == "0o711"  # traversable, not listable
    for name in program_users("mower"):
        assert oct(creds.key(name).stat().st_mode & 0o777) == "0o600"
    assert oct(creds.ca_key.stat().st_mode & 0o777) == "0o600"


def test_the_bridge_runs_only_when_asked_for(tmp_path):
    """`biomow up` keeps its program set; --bridge adds the OpenMower bridge with its own identity."""
    import configparser

    from services.tools.up.__main__ import supervisord_conf
    from shared.launcher import REPO

    assert supervisord_conf(tmp_path, bridge=False) == REPO / "deploy" / "supervisord.conf"
    plain = environment(tmp_path, tmp_path, "tls/127.0.0.1:7447", "mower", tmp_path / "c")
    assert not any(key.startswith("BIOMOW_BRIDGE__") for key in plain)
    env = environment(tmp_path, tmp_path, "tls/127.0.0.1:7447", "mower", tmp_path / "c", bridge=True)
    assert env["BIOMOW_BRIDGE__BUS__TLS__CERTIFICATE"].endswith("mower.bridge.pem")
    assert env["BIOMOW_DENSITY__POSE__SOURCE"] == "localisation" and "BIOMOW_DENSITY__POSE__SOURCE" not in plain  # one pose source
    assert env["BIOMOW_CAMERA__PUBLISH_POSE"] == "off" and "BIOMOW_CAMERA__PUBLISH_POSE" not in plain  # plain: the visual pose
    conf = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    conf.read(supervisord_conf(tmp_path, bridge=True))
    assert "services.bridge openmower" in conf.get("program:bridge", "command")
    assert parse_args(["--bridge"]).bridge and not parse_args([]).bridge
