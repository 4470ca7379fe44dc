"""``biomow up``: run router, actuator, density, embedder, camera and recorder under supervisord.

The same deploy/supervisord.conf a robot without systemd would use; every program restarts
after an unexpected exit. Ctrl-C (or SIGTERM) stops them all in reverse order.

Secure by default: on first run it creates the robot's credentials (a CA and one certificate
per service, operator and observer; files 0600) in ``<run-dir>/credentials`` and runs the
router with mutual TLS and access control on tls/127.0.0.1:7447, so only the density
service's identity can put a decision (docs/security.md). ``--insecure`` runs plain TCP on
loopback instead, and says so.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from shared.bus import DEFAULT_ROUTER, DEFAULT_SECURE_ROUTER
from shared.config import ConfigError, read_file
from shared.entrypoint import exit_now, tool_parser
from shared.keys import SERVICES
from shared.launcher import REPO, START_ORDER, service_env


def environment(run_dir: Path, configs: Path, endpoint: str, robot_id: str, credentials: Path | None = None,
                bridge: bool = False) -> dict[str, str]:
    """What supervisord passes on to its programs: paths, one bus endpoint and one robot id for all.

    With ``credentials`` (created there on first run), every program gets its TLS identity and
    the router its access control; without, the bus is plain TCP. ``bridge``: the OpenMower
    bridge is one of the programs too, and the density, the actuator's spots and the camera's
    pacing use its poses only (one source per key: the camera publishes none; without a bridge it
    publishes its visual pose, the one source configs/ name).
    """
    env = {
        **os.environ,
        "BIOMOW_PYTHON": sys.executable,
        "BIOMOW_ROOT": str(REPO),
        "BIOMOW_RUN": str(run_dir),
        "BIOMOW_CONFIGS": str(configs),
    }
    state = {"density": {"state_dir": run_dir / "state" / "density"}, "recorder": {"directory": run_dir / "recordings"}}
    if bridge:  # the mower's own localisation places the frames and the disc; the camera's visual pose is off
        # one source per key, named by every consumer (configs/ name "visual", the camera's, for a robot without --bridge)
        state["density"]["pose.source"] = "localisation"
        state["camera"] = {"publish_pose": "off", "pose.source": "localisation"}
        if _has_spots(configs / "actuator.toml"):  # an override would turn spots on in an actuator set up without them
            state["actuator"] = {"spots.pose.source": "localisation"}
    programs = (*START_ORDER, "bridge") if bridge else START_ORDER
    for service in programs:
        env = service_env(service, endpoint, robot_id, settings=state.get(service), base=env)
    if credentials is not None:
        from shared.security import secure_environment

        env |= secure_environment(credentials, robot_id, (*SERVICES, "bridge") if bridge else SERVICES, endpoint=endpoint)
    return env


def _has_spots(actuator_toml: Path) -> bool:
    """Whether this actuator settings file lifts the blade over spots (its ``[spots]`` table); a missing or bad file: no."""
    try:
        return isinstance(read_file(actuator_toml).get("spots"), dict)
    except (ConfigError, OSError):
        return False


def rust_log_note(environ: dict[str, str]) -> str | None:
    """What a ``RUST_LOG`` the programs inherit does to their logs; None when it is not set.

    The router's log then carries every line that filter lets through, uncapped (the user asked for
    them: :mod:`services.router.refusals`); supervisord still keeps each log to 3 x 5 MB.
    """
    if not environ.get("RUST_LOG"):
        return None
    return (f"RUST_LOG={environ['RUST_LOG']} is set: zenoh logs all it lets through in every program, the router's "
            "uncapped (each log still 3 x 5 MB at most); unset it for the quiet default")


def supervisord_conf(run_dir: Path, bridge: bool) -> Path:
    """deploy/supervisord.conf, with the bridge's program appended (into ``run_dir``) when it runs too."""
    conf = REPO / "deploy" / "supervisord.conf"
    if not bridge:
        return conf
    combined = run_dir / "supervisord.conf"
    combined.write_text(conf.read_text() + "\n" + (REPO / "deploy" / "supervisord-bridge.conf").read_text())
    return combined


def parse_args(argv=None) -> argparse.Namespace:
    parser = tool_parser("up", "Run the whole biomow process set under supervisord (restart on crash), "
        "with the settings files of --configs. `supervisorctl -c deploy/supervisord.conf status` "
        "(with the same BIOMOW_RUN) shows them.")
    parser.add_argument("--configs", type=Path, default=REPO / "configs", help="folder with <service>.toml (default configs/)")
    parser.add_argument("--run-dir", type=Path, default=Path("out/up"), help="logs, socket, bank state, recordings (default out/up)")
    parser.add_argument("--endpoint", help=f"router endpoint for all services (default {DEFAULT_SECURE_ROUTER}; "
                        f"{DEFAULT_ROUTER} with --insecure)")
    parser.add_argument("--robot-id", default="mower", help="this robot's id: every key is under biomow/<robot-id>/, and its "
                        "credentials name it (default mower)")
    parser.add_argument("--credentials", type=Path, help="credentials directory (created on first run; default <run-dir>/credentials)")
    parser.add_argument("--bridge", action="store_true", help="also run the OpenMower bridge (`biomow bridge openmower`, "
                        "<configs>/bridge.toml; docs/openmower.md)")
    parser.add_argument("--insecure", action="store_true", help="plain TCP on loopback, no TLS and no access control (anyone on the "
                        "board can turn the blades on)")
    args = parser.parse_args(argv)
    default = DEFAULT_ROUTER if args.insecure else DEFAULT_SECURE_ROUTER
    args.endpoint = args.endpoint or default
    if args.insecure and args.credentials:
        parser.error("--credentials and --insecure contradict each other")
    if not args.insecure and not args.endpoint.startswith("tls/"):
        parser.error(f"--endpoint {args.endpoint} is not a tls/ endpoint; the secure bus needs one (or say --insecure)")
    return args


def cli(argv=None) -> int:
    args = parse_args(argv)
    supervisord = shutil.which("supervisord", path=str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    if supervisord is None:
        print("biomow up: supervisord not found; pip install supervisor", file=sys.stderr)
        return 1
    missing = [s for s in (*SERVICES, *(["bridge"] if args.bridge else [])) if not (args.configs / f"{s}.toml").is_file()]
    if missing:
        print(f"biomow up: {args.configs} lacks {', '.join(s + '.toml' for s in missing)}", file=sys.stderr)
        return 2
    run_dir = args.run_dir.resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    credentials = None if args.insecure else (args.credentials or run_dir / "credentials").resolve()
    try:
        env = environment(run_dir, args.configs.resolve(), args.endpoint, args.robot_id, credentials, bridge=args.bridge)
    except (ValueError, OSError) as exc:  # unreadable or inconsistent credentials
        print(f"biomow up: {exc}", file=sys.stderr)
        return 2
    bus = f"secure bus (mutual TLS + access control, credentials in {credentials})" if credentials else "INSECURE bus (plain TCP, loopback)"
    programs = (*START_ORDER, "bridge") if args.bridge else START_ORDER
    print(f"biomow up: {', '.join(programs)} under supervisord on {args.endpoint}, {bus}; logs in {run_dir}; Ctrl-C stops all")
    if note := rust_log_note(os.environ):
        print(f"biomow up: {note}", file=sys.stderr)
    proc = subprocess.Popen([supervisord, "-n", "-c", str(supervisord_conf(run_dir, args.bridge))], env=env)

    def forward(signum: int, _frame: object) -> None:
        # supervisord stops every program (SIGTERM, then SIGKILL after stopwaitsecs) and exits.
        proc.send_signal(signal.SIGTERM)

    signal.signal(signal.SIGTERM, forward)
    signal.signal(signal.SIGINT, forward)
    return proc.wait()


if __name__ == "__main__":
    exit_now(cli())
