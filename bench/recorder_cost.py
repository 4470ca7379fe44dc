"""The recorder's CPU per sample by what it records (issue 34 item 3): a recording replayed through the recorder's writer.

Reads the samples of a recording (``.mcap`` from ``biomow up`` or bench/pipeline.py's run) and
writes them again, in their order, through :class:`services.recorder.series.RecordingSeries`
with configs/recorder.toml's settings (lz4 chunks, the same flushes) into a temporary directory,
once with every key and once without each of the heaviest keys, and prints the CPU (process
time, best of ``--repeat``) per second of the recording and per camera frame. The bus side of
the recorder (zenoh's receive and copy, the queue) is not in it: bench/pipeline.py measures the
whole process.

Run: ``python bench/recorder_cost.py RECORDING.mcap [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mcap.reader import make_reader  # noqa: E402

from services.recorder.series import RecordingSeries  # noqa: E402
from services.recorder.settings import RecorderSettings  # noqa: E402
from shared.config import load_settings  # noqa: E402
from shared.recording import Sample  # noqa: E402


def samples_of(path: Path) -> list[Sample]:
    with open(path, "rb") as f:
        return [Sample(ch.topic, bytes(m.data), m.publish_time, m.log_time) for _, ch, m in make_reader(f).iter_messages()]


def replay_cpu_s(samples: list[Sample], repeat: int) -> float:
    """Least process time of ``repeat`` replays of ``samples`` through a fresh RecordingSeries."""
    best = float("inf")
    for _ in range(repeat):
        with tempfile.TemporaryDirectory(prefix="recorder-cost-") as tmp:
            settings = load_settings(RecorderSettings, ROOT / "configs" / "recorder.toml", environ={},
                                     overrides={"directory": tmp})
            t0 = time.process_time()
            with RecordingSeries(settings) as series:
                for sample in samples:
                    series.write(sample)
            best = min(best, time.process_time() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", type=Path, help="an .mcap recording")
    parser.add_argument("--repeat", type=int, default=3, help="replays, the least CPU kept (default 3)")
    args = parser.parse_args(argv)
    samples = samples_of(args.recording)
    span_s = (samples[-1].log_ns - samples[0].log_ns) / 1e9 if len(samples) > 1 else float("nan")
    frames = sum(s.key.endswith("/camera/frame") for s in samples)
    by_key: dict[str, int] = {}
    for s in samples:
        by_key[s.key] = by_key.get(s.key, 0) + len(s.payload)
    heavy = sorted(by_key, key=by_key.get, reverse=True)[:3]
    print(f"{args.recording.name}: {len(samples)} samples over {span_s:.1f} s, {frames} frames, "
          f"{sum(by_key.values()) / span_s / 1e3:.0f} kB/s")
    print("| recorded | samples | kB/s | CPU ms per s | CPU ms per frame |\n|---|---|---|---|---|")
    for label, kept in [("every key", samples), *((f"all but {k.split('/', 2)[-1]}", [s for s in samples if s.key != k]) for k in heavy)]:
        cpu = replay_cpu_s(kept, args.repeat)
        print(f"| {label} | {len(kept)} | {sum(len(s.payload) for s in kept) / span_s / 1e3:.0f} | {1e3 * cpu / span_s:.2f} | "
              f"{1e3 * cpu / frames:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
