"""``python -m services.density`` / ``biomow density``."""

from services.density.service import main
from services.density.settings import DensityServiceSettings
from shared.entrypoint import exit_now, run_service


def cli(argv=None) -> int:
    return run_service(
        "density",
        "Judge each embedding against the lawn's memory bank: patrol to learn the lawn, then mow "
        "(dense, common grass) or spare (rare plants). Control (no biomow command for it yet): a "
        "zenoh query on biomow/<robot>/density/control with a biomow.Command payload, op mow "
        "(end the patrol), reset (new patrol, old bank set aside), snapshot or status; the "
        "biomow.Reply carries the density stats.",
        DensityServiceSettings,
        main,
        argv,
        example=("density.k=50", "state_dir=/var/lib/biomow/density"),
    )


if __name__ == "__main__":
    exit_now(cli())
