"""``python -m services.recorder`` / ``biomow recorder``."""

from services.recorder.service import main
from services.recorder.settings import RecorderSettings
from shared.entrypoint import exit_now, run_service


def cli(argv=None) -> int:
    return run_service(
        "recorder",
        "Record biomow/<robot>/** (or --set key=...) into rotating MCAP files; see `biomow record info` and `biomow replay`.",
        RecorderSettings,
        main,
        argv,
        example=("directory=/data/recordings", "key=camera/frame"),
    )


if __name__ == "__main__":
    exit_now(cli())
