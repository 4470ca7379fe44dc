"""``python -m services.camera`` / ``biomow camera``."""


from services.camera.service import main
from services.camera.settings import CameraSettings
from shared.entrypoint import exit_now, run_service


def cli(argv=None) -> int:
    return run_service("camera", "Publish camera frames as JPEG Frames on biomow/<robot>/camera/frame.", CameraSettings, main, argv,
                       example=("fps=5", "source.type=folder", "source.path=/my/photos"))


if __name__ == "__main__":
    exit_now(cli())
