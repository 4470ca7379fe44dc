"""``biomow bridge openmower`` (``python -m services.bridge openmower``): OpenMower on biomow's bus.

``biomow bridge standin`` runs a stand-in OpenMower (robot state in xbot_monitoring's format,
obeying its actions) on a broker, to try the bridge and Home Assistant without a robot.
"""

from __future__ import annotations

import sys

from services.bridge.service import main
from services.bridge.settings import BridgeSettings
from shared.entrypoint import exit_now, run_service

USAGE = "usage: biomow bridge {openmower,standin} [options]   (biomow bridge openmower --help)"


def cli(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(USAGE + "\n\n  openmower  OpenMower (or Mowgli) over MQTT: pose and mower state in, overlay and Home Assistant out"
              "\n  standin    a stand-in OpenMower on a broker, for trying the bridge without a robot")
        return 0 if args else 2
    stack, rest = args[0], args[1:]
    if stack == "standin":
        from services.bridge.standin import cli as standin_cli

        return standin_cli(rest)
    if stack != "openmower":
        print(f"biomow bridge: unknown mower stack {stack!r}\n{USAGE}", file=sys.stderr)
        return 2
    return run_service(
        "bridge",
        "Bridge an OpenMower robot (xbot_monitoring's MQTT) onto biomow's bus: its pose onto localisation/pose, "
        "its state onto mower/state (the actuator keeps the blade off while it is docked, charging, in an emergency "
        "or not mowing: safety.mower_state = \"require\"), biomow's spared places onto OpenMower's map overlay; "
        "with --homeassistant also Home Assistant's MQTT discovery (docs/openmower.md).",
        BridgeSettings,
        main,
        rest,
        options=lambda p: p.add_argument("--homeassistant", action="store_true",
                                         help="announce biomow to Home Assistant (MQTT discovery): blade, spared share, "
                                              "σ_D, stage, health; end patrol and the spare share as controls"),
        option_overrides=lambda a: {"homeassistant": {"enabled": True}} if a.homeassistant else {},
        example=("openmower.overlay.enabled=false", "openmower.state_timeout_s=5"),
    )


if __name__ == "__main__":
    exit_now(cli())
