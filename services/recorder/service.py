"""The recorder service: everything under ``biomow/<robot>/**`` into rotating MCAP files.

The subscriber callback only stamps the receive time and enqueues (bounded, drop-newest by
default), so a slow disk never back-pressures the bus; the loop below writes, and every drop is
counted in the heartbeat and written into the file as a drop record. A full or failing disk
does not end the process: the heartbeat's state says ``disk-full`` (or ``write-error``), the lost
samples are counted, and recording resumes once the disk takes writes again.
"""

from __future__ import annotations

import threading
import time

import zenoh

from shared.recording import Sample
from services.recorder.series import RecordingSeries
from services.recorder.settings import RecorderSettings
from shared.metrics import Counters
from shared.runtime import Runtime

def sample_of(counters: Counters):
    """What the recorder keeps of a zenoh sample: zenoh timestamp and wall-clock receive time."""

    def to_sample(sample: zenoh.Sample) -> Sample | None:
        received = time.time_ns()
        if sample.kind != zenoh.SampleKind.PUT:
            counters.inc("ignored_deletes")
            return None
        stamp = sample.timestamp
        published = stamp.get_time_as_ntp64().as_nanos() if stamp is not None else received
        return Sample(str(sample.key_expr), sample.payload.to_bytes(), published, received)

    return to_sample


def main(settings: RecorderSettings, stop: threading.Event | None = None) -> int:
    """Record until ``stop`` is set; the open file is closed with its summary.

    Returns:
        The number of samples written.

    Raises:
        RecorderError: the directory is unusable (before the bus opens).
    """
    stop = stop or threading.Event()
    key = settings.record_key()
    with RecordingSeries(settings) as files:
        with Runtime("recorder", settings, stop, detail=files.detail) as rt:
            _count_into(files, rt)
            box = rt.inbox(key, settings.queue_size, settings.overflow, item=sample_of(rt.counters))
            rt.log.info("recording %s into %s/ (%s, %s when behind)", key, files.directory, settings.compression, settings.overflow)
            while not stop.is_set():
                rt.beat()
                # Wakes for samples, for the next flush or rotation, or for stop (the inbox stops
                # waiting then).
                samples = box.get_batch(256, timeout=min(rt.idle_wait_s, files.seconds_to_next_tick()))
                for sample in samples:
                    _write(rt, files, sample)
                files.tick(rt.counters.get("dropped"))
                rt.state = "running" if files.state == "recording" else files.state
                if samples:  # let the next batch gather: one wake-up per batch, not per sample
                    stop.wait(min(settings.write_batch_s, files.seconds_to_next_tick()))
        # The session is closed: nothing more arrives. Keep what was already queued.
        for sample in box.get_batch(box.maxsize, timeout=0):
            _write(rt, files, sample)
        files.tick(rt.counters.get("dropped"))
    return files.messages


def _count_into(files: RecordingSeries, rt: Runtime) -> None:
    """Disk counters (what a full disk cost, what retention deleted) go into the heartbeat."""
    for name, n in files.counters.snapshot().items():  # counted before the bus opened
        if n and name not in rt.counters.BASE:
            rt.counters.inc(name, n)
    for name in ("dropped_disk_full", "deleted_files"):
        rt.counters.inc(name, 0)  # always in the heartbeat, so a watcher sees them stay at 0
    files.counters = rt.counters
    rt.state = "running" if files.state == "recording" else files.state


def _write(rt: Runtime, files: RecordingSeries, sample: Sample) -> None:
    if files.write(sample):
        rt.counters.inc("processed")
        rt.observe_latency((time.time_ns() - sample.log_ns) / 1e6)
