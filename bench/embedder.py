"""Embedder benchmark: img/s and latency per backbone, fast paths against a naive baseline.

For each backbone it measures, in one run and on the same machine:
  * baseline: eager fp32, unfused, NCHW, batch 1, torch's default thread count;
  * each configured fast path (engine x precision x threads) at batch 1 and over a batch sweep,
    reporting the best batch.
Throughput is images per second of wall time; latency is per forward call (one batch).
GFLOP/s counts 2 FLOPs per multiply-add of every conv/linear layer in the feature path.

The Pl@ntNet ResNet50 runs with random weights of the right structure, written to a
temporary file in the release's checkpoint format and loaded through ``load_backbone``.

  python bench/embedder.py                      # short: ~1-2 min on 2 cores
  python bench/embedder.py --threads 1,2 --seconds 5 --json out.json

``--patches`` instead measures what issue 21's patch features cost, side by side in one process:
today's frame-level path (centre crop, the embedding alone) against the
whole view with patches, in ms of CPU per image at 10 Hz on one thread, and the network cut
after the stride-16 stage (what the patches need) against the whole network.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from shared.backbones import (  # noqa: E402
    EfficientNetLite0Settings,
    PlantNetResNet50Settings,
    cpu_has_bf16,
    decode_jpeg,
    efficientnet_lite0_weights_path,
    load_backbone,
    save_plantnet_checkpoint,
)
from shared.backbones.batch import InputBatch  # noqa: E402
from shared.backbones.efficientnet_lite0 import EfficientNetLite0  # noqa: E402
from shared.backbones.fuse import fold_all  # noqa: E402
from shared.backbones.onnx_engine import OUTPUTS, OnnxRunner, export_onnx  # noqa: E402
from shared.backbones.preprocess import IMAGENET, TF_LITE, Normalization  # noqa: E402
from shared.backbones.registry import load_efficientnet_lite0  # noqa: E402
from shared.backbones.resnet50 import ResNet50, randomize_  # noqa: E402

BASELINE = dict(engine="eager", precision="fp32", channels_last=False, fuse_bn=False, warmup=False)


@dataclass
class Row:
    backbone: str
    config: str
    threads: int
    batch: int
    img_s: float
    p50_ms: float
    p99_ms: float
    gflop_s: float
    load_s: float
    others_cores: float


def count_macs(net: nn.Module, size: int = 224, method: str = "features") -> int:
    """Multiply-adds of one image through ``net.<method>`` (conv and linear layers)."""
    macs = 0

    def hook(m: nn.Module, inp: tuple[torch.Tensor, ...], out: torch.Tensor) -> None:
        nonlocal macs
        if isinstance(m, nn.Conv2d):
            k = m.kernel_size[0] * m.kernel_size[1] * m.in_channels // m.groups
            macs += out.numel() * k
        elif isinstance(m, nn.Linear):
            macs += out.numel() * m.in_features

    handles = [m.register_forward_hook(hook) for m in net.modules()
               if isinstance(m, (nn.Conv2d, nn.Linear))]
    with torch.inference_mode():
        getattr(net.eval(), method)(torch.zeros(1, 3, size, size))
    for h in handles:
        h.remove()
    return macs


class OthersCpu:
    """CPU used by *other* processes while a measurement runs, in cores (0 = machine was ours).

    The development machine has 2 cores shared with other work; a measurement with another
    busy process on it is not comparable, and this says so per row.
    """

    def __enter__(self) -> "OthersCpu":
        self._busy0, self._own0, self._t0 = _busy_s(), _own_cpu_s(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        wall = time.perf_counter() - self._t0
        others = (_busy_s() - self._busy0) - (_own_cpu_s() - self._own0)
        self.cores = max(0.0, others / wall) if wall > 0 else 0.0


def _busy_s() -> float:
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    except OSError:
        return 0.0
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def wait_idle(limit: float, timeout: float) -> None:
    """Blocks until other processes use less than ``limit`` cores over 1 s (or timeout)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with OthersCpu() as probe:
            time.sleep(1.0)
        if probe.cores < limit:
            return
    print(f"  (machine still busy after {timeout:.0f} s; measuring anyway)", flush=True)


def measure(backbone, batch: int, seconds: float) -> tuple[float, float, float]:
    """(img/s, p50 ms, p99 ms) of ``backbone.embed`` on an N x 3 x 224 x 224 batch."""
    x = np.random.default_rng(0).standard_normal((batch, 3, 224, 224), dtype=np.float32)
    for _ in range(3):
        backbone.embed(x)
    times: list[float] = []
    start = time.perf_counter()
    while time.perf_counter() - start < seconds or len(times) < 5:
        t0 = time.perf_counter()
        backbone.embed(x)
        times.append(time.perf_counter() - t0)
    t = np.asarray(times)
    p50, p99 = np.percentile(t, [50, 99]) * 1e3
    return batch * len(t) / t.sum(), float(p50), float(p99)


def measure_decode(seconds: float) -> dict[str, float]:
    """Decode + preprocess of a 1280x720 camera-like JPEG, the CPU work before the network."""
    import cv2
    from skimage import data as skdata

    from shared.backbones.preprocess import TF_LITE, preprocess_bgr

    frame = cv2.resize(np.ascontiguousarray(skdata.chelsea()[:, :, ::-1]), (1280, 720))
    jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    times = {"decode_ms": [], "preprocess_ms": []}
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        bgr = decode_jpeg(jpeg)
        t1 = time.perf_counter()
        preprocess_bgr(bgr, TF_LITE)
        t2 = time.perf_counter()
        times["decode_ms"].append((t1 - t0) * 1e3)
        times["preprocess_ms"].append((t2 - t1) * 1e3)
    return {k: float(np.median(v)) for k, v in times.items()} | {"jpeg_bytes": len(jpeg)}


def run(args: argparse.Namespace) -> list[Row]:
    with tempfile.TemporaryDirectory(prefix="bench-embedder-") as tmp:
        return _run(args, Path(tmp) / "resnet50_weights_best_acc.tar")


def _run(args: argparse.Namespace, plantnet: Path) -> list[Row]:
    default_threads = torch.get_num_threads()
    save_plantnet_checkpoint(randomize_(ResNet50(), seed=0).state_dict(), plantnet)
    backbones = {
        "efficientnet-lite0": (lambda **kw: EfficientNetLite0Settings(**kw), EfficientNetLite0()),
        "plantnet-resnet50": (
            lambda **kw: PlantNetResNet50Settings(weights=plantnet, **kw), ResNet50()),
    }
    precisions = [p for p in args.precision.split(",") if p != "bf16" or cpu_has_bf16()]
    threads = [default_threads if t == "default" else int(t) for t in args.threads.split(",")]
    rows: list[Row] = []
    for name in args.backbones.split(","):
        make, arch = backbones[name]
        gmacs = count_macs(arch) / 1e9

        def record(config: str, n_threads: int, settings, batches: list[int]) -> None:
            torch.set_num_threads(n_threads)
            t0 = time.perf_counter()
            backbone = load_backbone(settings)
            load_s = time.perf_counter() - t0
            for b in batches:
                if args.wait_idle:
                    wait_idle(0.15, args.wait_idle)
                with OthersCpu() as others:
                    img_s, p50, p99 = measure(backbone, b, args.seconds)
                rows.append(Row(name, config, n_threads, b, img_s, p50, p99,
                                img_s * 2 * gmacs, load_s, others.cores))
                print(f"  {name:18s} {config:16s} threads={n_threads} batch={b:<3d} "
                      f"{img_s:7.1f} img/s  p50 {p50:7.2f} ms  p99 {p99:7.2f} ms  "
                      f"(others used {others.cores:.2f} cores)", flush=True)

        print(f"{name}: {gmacs:.3f} GMAC per image", flush=True)
        record("baseline", default_threads, make(**BASELINE), [1])
        for engine in args.engine.split(","):
            for precision in precisions:
                if engine == "onnxruntime" and precision != "fp32":
                    continue  # ONNX Runtime runs this network in fp32 only
                for n in threads:
                    settings = make(engine=engine, precision=precision,
                                    max_batch=max(args.batches), threads=n)
                    record(f"{engine}-{precision}", n, settings, args.batches)
    torch.set_num_threads(default_threads)
    return rows


def summarise(rows: list[Row]) -> str:
    """Markdown: per backbone and config, batch 1 and best batch against the baseline."""
    lines = ["| backbone | config | threads | b1 img/s | b1 p50 ms | b1 p99 ms | best batch | "
             "img/s | p50 ms | p99 ms | GFLOP/s | × baseline (b1 / best) | others' cores |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in dict.fromkeys(r.backbone for r in rows):
        base = next(r for r in rows if r.backbone == name and r.config == "baseline")
        groups = dict.fromkeys((r.config, r.threads) for r in rows if r.backbone == name)
        for config, threads in groups:
            g = [r for r in rows
                 if r.backbone == name and (r.config, r.threads) == (config, threads)]
            one = next(r for r in g if r.batch == 1)
            best = max(g, key=lambda r: r.img_s)
            lines.append(
                f"| {name} | {config} | {threads} | {one.img_s:.1f} | {one.p50_ms:.2f} | "
                f"{one.p99_ms:.2f} | {best.batch} | {best.img_s:.1f} | {best.p50_ms:.1f} | "
                f"{best.p99_ms:.1f} | {best.gflop_s:.1f} | {one.img_s / base.img_s:.2f} / "
                f"{best.img_s / base.img_s:.2f} | {max(r.others_cores for r in g):.2f} |"
            )
    return "\n".join(lines)


PAUSE_S = 0.1  # between images, as between camera frames at 10 Hz: caches go cold as they do in service


def _folded(name: str) -> tuple[nn.Module, Normalization]:
    """The network with BatchNorm folded (as the engine does), and its normalisation."""
    if name == "efficientnet-lite0":
        net, _, _ = load_efficientnet_lite0(efficientnet_lite0_weights_path())
        norm = TF_LITE
    else:
        net, norm = randomize_(ResNet50(), seed=0), IMAGENET
    net.eval().requires_grad_(False)
    return fold_all(net, net.conv_bn_pairs()), norm


def patch_variants(name: str, frames: list[bytes], size: tuple[int, int]) -> dict[str, Callable[[int], object]]:
    """What one frame costs, by route: each takes a frame's index and does all of that route's work.

    The graphs are the engine's own export (ONNX Runtime, one thread, as the service runs it):
    ``features`` alone is the graph before issue 21, ``features + patches`` the one shipped now,
    ``patches`` the network cut after the stride-16 stage.
    """
    net, norm = _folded(name)
    one = EfficientNetLite0Settings(threads=1)
    graphs = {outs: OnnxRunner(export_onnx(net, 224, outs), one) for outs in OUTPUTS}
    crop, whole = InputBatch(norm, 1), InputBatch(norm, 1, view="whole")

    def prepared(batch: InputBatch, i: int) -> torch.Tensor:
        batch.clear()
        batch.add_jpeg(frames[i % len(frames)], *size)
        return torch.from_numpy(batch.nhwc).permute(0, 3, 1, 2)

    fixed = prepared(whole, 0).clone()
    return {
        "decode + centre-crop input": lambda i: prepared(crop, i),
        "decode + whole-view input": lambda i: prepared(whole, i),
        "network: embedding only (graph before issue 21)": lambda i: graphs[("features",)](fixed),
        "network: embedding + patches (shipped graph)": lambda i: graphs[("features", "patches")](fixed),
        "network up to stride 16: patches only": lambda i: graphs[("patches",)](fixed),
        "**today: centre crop → embedding**": lambda i: graphs[("features",)](prepared(crop, i)),
        "shipped graph, centre crop → embedding": lambda i: graphs[("features", "patches")](prepared(crop, i))[0],
        "**whole view → embedding + float16 patches**":
            lambda i: graphs[("features", "patches")](prepared(whole, i))[1].numpy().astype(np.float16),
    }


def patch_report(backbones: list[str], images: int, idle_s: float = 0.0) -> str:
    """Markdown: CPU ms per image of every route in :func:`patch_variants`, interleaved image by image."""
    from services.camera.service import encode_jpeg
    from services.camera.sources.sim import SyntheticSettings, SyntheticSource

    torch.set_num_threads(1)
    lines = []
    for name in backbones:
        arch = EfficientNetLite0() if name == "efficientnet-lite0" else ResNet50()
        whole, upto = count_macs(arch), count_macs(arch, method="patch_features")
        lines.append(f"{name}: {whole / 1e9:.3f} GMAC per image, {upto / 1e9:.3f} of them up to the stride-16 stage "
                     f"({100 * upto / whole:.0f} %)")
    lines += ["", "| backbone | frame | route | CPU ms / image (median) | p90 | others' cores |", "|---|---|---|---|---|---|"]
    for size in ((455, 256), (1920, 1080)):
        with SyntheticSource(SyntheticSettings(width=size[0], height=size[1], seed=3, drive="lock-step")) as source:
            frames = [encode_jpeg(source.read(), 90) for _ in range(8)]
        for name in backbones:
            variants = patch_variants(name, frames, size)
            spent: dict[str, list[float]] = {k: [] for k in variants}
            for fn in variants.values():
                fn(0), fn(1)  # warm
            if idle_s:
                wait_idle(0.15, idle_s)
            with OthersCpu() as others:
                for i in range(images):
                    for route, fn in variants.items():  # interleaved: drift and neighbours hit every route alike
                        time.sleep(PAUSE_S)
                        t0 = time.thread_time()
                        fn(i)
                        spent[route].append((time.thread_time() - t0) * 1e3)
            for route, ms in spent.items():
                lines.append(f"| {name} | {size[0]}x{size[1]} | {route} | {np.median(ms):.2f} | {np.percentile(ms, 90):.2f} "
                             f"| {others.cores:.2f} |")
            print(f"  {name} {size[0]}x{size[1]}: done (others used {others.cores:.2f} cores)", flush=True)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n", 1)[1])
    parser.add_argument("--backbones", default="efficientnet-lite0,plantnet-resnet50")
    parser.add_argument("--engine", default="jit,onnxruntime", help="comma list of eager,jit,onnxruntime")
    parser.add_argument("--precision", default="fp32,bf16",
                        help="comma list; bf16 is skipped on CPUs without native bf16")
    parser.add_argument("--threads", default="default",
                        help="comma list of intra-op thread counts ('default' = torch's)")
    parser.add_argument("--batches", default="1,4,8,16",
                        type=lambda s: sorted({int(b) for b in s.split(",")} | {1}))
    parser.add_argument("--seconds", type=float, default=2.0, help="per measurement")
    parser.add_argument("--json", type=Path, help="also write every row here")
    parser.add_argument("--patches", action="store_true", help="measure the patch features' cost instead")
    parser.add_argument("--images", type=int, default=100, help="with --patches: timed images per route")
    parser.add_argument("--wait-idle", type=float, default=0.0, metavar="S",
                        help="before each measurement wait up to S seconds for other processes "
                        "to go idle (shared machines)")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", category=DeprecationWarning)

    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch "
          f"{torch.__version__}, default threads {torch.get_num_threads()}, native bf16: "
          f"{cpu_has_bf16()}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}",
          flush=True)
    if args.patches:
        print(patch_report(args.backbones.split(","), args.images, args.wait_idle), flush=True)
        return 0
    decode = measure_decode(min(args.seconds, 1.0))
    print(f"decode 1280x720 JPEG ({decode['jpeg_bytes']} B): {decode['decode_ms']:.2f} ms, "
          f"preprocess: {decode['preprocess_ms']:.2f} ms", flush=True)
    rows = run(args)
    print()
    print(summarise(rows))
    print("\nothers' cores: CPU other processes used during the measurement; above ~0.1 the "
          "row is pessimistic (intra-op threads wait on a shared core)")
    if args.json:
        args.json.write_text(json.dumps({"decode": decode, "rows": [asdict(r) for r in rows]},
                                        indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
