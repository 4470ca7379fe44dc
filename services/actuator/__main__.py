"""``python -m services.actuator`` / ``biomow actuator``."""


from services.actuator.service import main
from services.actuator.settings import ActuatorSettings
from shared.entrypoint import exit_now, run_service


def cli(argv=None) -> int:
    return run_service(
        "actuator",
        "Drive the blade relay from density decisions; blades off unless a fresh mow decision says otherwise.",
        ActuatorSettings,
        main,
        argv,
    )


if __name__ == "__main__":
    exit_now(cli())
