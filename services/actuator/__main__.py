"""``python -m services.actuator`` / ``biomow actuator``.

By default this process is the watchdog parent and the decision loop runs in a child
(:mod:`services.actuator.watchdog`); ``watchdog.enabled = false`` runs the loop in-process.
"""

import sys

from pydantic import ValidationError

from services.actuator.service import main
from services.actuator.settings import ActuatorSettings
from services.actuator.watchdog import CHILD_FLAG, Kicker, follow_parent, guard
from shared.entrypoint import exit_now, run_main, run_service


def guarded_main(settings: ActuatorSettings, stop):
    if settings.watchdog.enabled:
        return guard(settings, stop)
    # In-process: no parent to kick, but systemd's READY/WATCHDOG still come from the loop.
    return main(settings, stop, kick=Kicker(None, settings.watchdog.timeout_s))


def run_child(write_fd: int, fired: int, parent_pid: int) -> int:
    """The watchdog's child: settings JSON on stdin, kicks on ``write_fd``, dies with ``parent_pid``."""
    try:
        settings = ActuatorSettings.model_validate_json(sys.stdin.buffer.read())
    except ValidationError as exc:
        print(f"biomow actuator: the watchdog passed settings this version cannot read: {exc}", file=sys.stderr)
        return 2
    kick = Kicker(write_fd, settings.watchdog.timeout_s)

    def child_main(s: ActuatorSettings, stop) -> None:
        follow_parent(parent_pid)
        main(s, stop, kick=kick, watchdog_fired=fired)

    return run_main("actuator", settings, child_main)


def cli(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == [CHILD_FLAG] and len(args) == 4:
        return run_child(int(args[1]), int(args[2]), int(args[3]))
    return run_service(
        "actuator",
        "Drive the blade relay from density decisions; blades off unless a fresh mow decision says otherwise. "
        "The decision loop runs under an external watchdog that kills it and drives the relay off if it freezes.",
        ActuatorSettings,
        guarded_main,
        argv,
        example=("safety.deadman_s=0.5", "relay.type=gpiod", "relay.line=17"),
    )


if __name__ == "__main__":
    exit_now(cli())
