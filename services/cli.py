"""The ``biomow`` command: one sub-command per service and tool."""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": ("services.tools.demo.__main__", "the main job on built-in defaults (see README)"),
    "router": ("services.router.__main__", "run the zenoh router the services connect to"),
    "camera": ("services.camera.__main__", "publish camera frames (synthetic lawn by default)"),
    "embedder": ("services.embedder.__main__", "turn frames into CNN embeddings"),
    "density": ("services.density.__main__", "kNN density: mow or spare each frame"),
    "actuator": ("services.actuator.__main__", "drive the blade relay, failing safe"),
    "recorder": ("services.recorder.__main__", "record the bus to MCAP files"),
    "replay": ("services.tools.replay.__main__", "republish recordings, original timing or --speed X"),
    "record": ("services.tools.record.__main__", "inspect and convert recordings: record info FILE, record export IN OUT (for Foxglove)"),
    "embed": ("services.tools.embed.__main__", "embed image folders / videos offline into an .npz"),
    "evaluate": ("services.tools.evaluate.__main__", "offline mow/spare decisions over image folders → CSV + contact sheet"),
    "analyze": ("services.tools.analyze.__main__", "σ_D table, t-SNE/PCA map, density histograms of image folders / videos"),
    "bridge": ("services.bridge.__main__", "a mower stack on the bus: bridge openmower (MQTT; --homeassistant)"),
    "up": ("services.tools.up.__main__", "run every service under supervisord (restart on crash)"),
    "tap": ("services.tools.tap.__main__", "print messages or rates on a key (like ros2 topic echo/hz)"),
    "web": ("services.tools.web.__main__", "live page: camera, decision, blades, health, end patrol (loopback :8080)"),
    "foxglove": ("services.tools.foxglove.__main__", "the bus live in Foxglove: images, pose, decisions, health (loopback ws :8765)"),
    "map": ("services.tools.map.__main__", "the biodiversity map: per place spared, visits, days since mown, local σ_D"),
    "calibrate": ("services.tools.calibrate.__main__", "camera → ground: the density's [camera] block from four marks in a photo, drawn over it"),
    "season": ("services.tools.season.__main__", "weekly sessions on a growing lawn: strategies compared over a season"),
    "certs": ("services.tools.certs.__main__", "TLS credentials for the secure bus: certs init DIR, certs issue NAME --role ROLE"),
}


def usage() -> str:
    lines = ["usage: biomow COMMAND [options]   (biomow COMMAND --help for each; biomow --version)", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items() if _available(name)]
    return "\n".join(lines)


def _available(name: str) -> bool:
    return importlib.util.find_spec(COMMANDS[name][0].rsplit(".", 1)[0]) is not None


def version() -> str:
    """The installed biomow's version (pyproject.toml's, when run from a checkout that was never installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("biomow")
    except PackageNotFoundError:
        import tomllib
        from pathlib import Path

        return tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]["version"]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in {"-h", "--help", "help"}:
        print(usage())
        return 0
    if argv[0] in {"-V", "--version", "version"}:
        print(f"biomow {version()} (Python {sys.version.split()[0]})")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS or not _available(name):
        print(f"biomow: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return module.cli(rest)


def run() -> None:
    """Console-script entry: ``main`` then a clean exit, quiet on a closed pipe (see shared.entrypoint.run_cli)."""
    from shared.entrypoint import run_cli

    run_cli(main)


if __name__ == "__main__":
    run()
