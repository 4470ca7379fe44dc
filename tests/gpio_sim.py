"""A simulated GPIO chip from the kernel's gpio-sim (configfs), for testing the gpiod relay."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

CONFIGFS = Path("/sys/kernel/config/gpio-sim")


@contextmanager
def simulated_chip(lines: int = 1, name: str = f"biomow-test-{os.getpid()}"):
    """Yield ``(chip_device_path, read_line(offset) -> 0|1)`` for a live gpio-sim chip."""
    device = CONFIGFS / name
    bank = device / "gpio-bank0"
    bank.mkdir(parents=True)
    try:
        (bank / "num_lines").write_text(str(lines))
        (device / "live").write_text("1")
        chip = (bank / "chip_name").read_text().strip()
        dev_name = (device / "dev_name").read_text().strip()
        base = Path("/sys/devices/platform") / dev_name / chip

        def read_line(offset: int) -> int:
            return int((base / f"sim_gpio{offset}" / "value").read_text().strip())

        yield f"/dev/{chip}", read_line
    finally:
        if (device / "live").exists():
            (device / "live").write_text("0")
        bank.rmdir()
        device.rmdir()
