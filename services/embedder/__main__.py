"""``python -m services.embedder`` / ``biomow embedder``."""


from services.embedder.service import main
from services.embedder.settings import EmbedderSettings
from shared.entrypoint import exit_now, run_service


def cli(argv=None) -> int:
    return run_service(
        "embedder",
        "Turn camera Frames into backbone embeddings (EfficientNet-Lite0 by default, or the Pl@ntNet ResNet50).",
        EmbedderSettings,
        main,
        argv,
        example=("backbone.threads=2", "queue_size=4"),
    )


if __name__ == "__main__":
    exit_now(cli())
