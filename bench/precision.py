"""Lower-precision EfficientNet-Lite0 against the shipped fp32 path: CPU per image and cosine.

Issue #16 asks for an embedder ≤ 8 ms of CPU per frame while every fast path keeps cosine
≥ 0.999 to the reference embeddings. This measures the candidates that could get there, on one
thread at camera rate (a pause before each image, as between frames), on synthetic lawn views
and real photos, so the verdict in docs/bench-pipeline.md can be rerun:

  * ``onnxruntime fp32`` — the shipped engine (the reference for cosine and time);
  * ``onnxruntime int8`` — static post-training quantisation (QDQ, per-channel int8 weights,
    uint8 activations), calibrated on lawn views from another seed, with MinMax, Percentile or
    Entropy calibration;
  * ``torch fp16`` — the folded network in float16 (TorchScript).

Run: ``python bench/precision.py [--calibration MinMax,Percentile,Entropy] [--images 40]``.
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.camera.sources.sim import SyntheticSettings, SyntheticSource  # noqa: E402
from shared.backbones import EfficientNetLite0Settings  # noqa: E402
from shared.backbones.fuse import fold_all  # noqa: E402
from shared.backbones.onnx_engine import OnnxRunner, export_onnx  # noqa: E402
from shared.backbones.preprocess import TF_LITE, preprocess_bgr  # noqa: E402
from shared.backbones.registry import efficientnet_lite0_weights_path, load_efficientnet_lite0  # noqa: E402

PAUSE_S = 0.05  # between images, as between camera frames: caches go cold as they do in service


def lawn_inputs(n: int, seed: int) -> list[np.ndarray]:
    with SyntheticSource(SyntheticSettings(width=455, height=256, seed=seed, drive="lock-step")) as source:
        return [preprocess_bgr(source.read(), TF_LITE) for _ in range(n)]


def photo_inputs() -> list[np.ndarray]:
    from skimage import data

    return [preprocess_bgr(np.ascontiguousarray(p()[:, :, ::-1]), TF_LITE)
            for p in (data.astronaut, data.chelsea, data.coffee, data.rocket)]


def folded_lite0() -> nn.Module:
    net, _, _ = load_efficientnet_lite0(efficientnet_lite0_weights_path())
    net.eval().requires_grad_(False)
    fold_all(net, net.conv_bn_pairs())
    return net


def ort_session(model: bytes | str):
    """The shipped engine's session (one thread, no spinning) on ``model``, fed one C x H x W input."""
    runner = OnnxRunner(model, EfficientNetLite0Settings(threads=1))
    return lambda x: runner(torch.from_numpy(x[None]))[0].numpy()


def int8_model(fp32: bytes, calibration: list[np.ndarray], method: str, folder: Path) -> str:
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(calibration)

        def get_next(self):
            x = next(self.items, None)
            return None if x is None else {"x": np.ascontiguousarray(x.transpose(1, 2, 0))[None]}

    (folder / "fp32.onnx").write_bytes(fp32)
    quant_pre_process(str(folder / "fp32.onnx"), str(folder / "pre.onnx"))
    out = folder / f"int8-{method}.onnx"
    quantize_static(str(folder / "pre.onnx"), str(out), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=getattr(CalibrationMethod, method))
    return str(out)


def torch_fp16(net: nn.Module):
    half = copy.deepcopy(net).half().to(memory_format=torch.channels_last)

    class F16(nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return half.features(x.half().contiguous(memory_format=torch.channels_last)).float()

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        graph = torch.jit.freeze(torch.jit.trace(F16().eval(), torch.zeros(1, 3, 224, 224), check_trace=False))

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return graph(torch.from_numpy(x[None]))[0].numpy()
    return run


def cpu_ms(fn, inputs: list[np.ndarray], n: int) -> float:
    for x in inputs[:3]:
        fn(x)
    spent = []
    for i in range(n):
        time.sleep(PAUSE_S)
        t0 = time.thread_time()
        fn(inputs[i % len(inputs)])
        spent.append(time.thread_time() - t0)
    return float(np.median(spent) * 1e3)


def cosines(fn, reference, inputs: list[np.ndarray]) -> np.ndarray:
    out = []
    for x in inputs:
        a, b = fn(x), reference(x)
        out.append(float(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calibration", default="MinMax,Percentile,Entropy",
                        help="ORT calibration methods for int8, comma-separated (default all three)")
    parser.add_argument("--images", type=int, default=40, help="timed images per candidate (default 40)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    lawn, photos = lawn_inputs(32, seed=7), photo_inputs()
    calibration = lawn_inputs(64, seed=1)
    net = folded_lite0()
    fp32 = export_onnx(net, 224, outputs=("features",))  # the embedding alone, as measured in docs/bench-pipeline.md
    reference = ort_session(fp32)
    candidates = {"onnxruntime fp32 (shipped)": reference, "torch fp16 (jit)": torch_fp16(net)}
    with tempfile.TemporaryDirectory() as tmp:
        for method in args.calibration.split(","):
            candidates[f"onnxruntime int8 ({method})"] = ort_session(int8_model(fp32, calibration, method, Path(tmp)))
        print("| candidate | CPU ms per image (1 thread, 10 Hz) | cosine min, lawn | cosine min, photos | mean |")
        print("|---|---|---|---|---|")
        for name, fn in candidates.items():
            lawn_cos, photo_cos = cosines(fn, reference, lawn), cosines(fn, reference, photos)
            print(f"| {name} | {cpu_ms(fn, lawn, args.images):.2f} | {lawn_cos.min():.5f} | "
                  f"{photo_cos.min():.5f} | {np.concatenate([lawn_cos, photo_cos]).mean():.5f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
