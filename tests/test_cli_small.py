"""The small things a first hour meets: --version, help that comes at once and names every option, progress bars."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest

from tests.harness import REPO


def python(code: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120, **kwargs)


def test_version():
    run = subprocess.run([sys.executable, "-m", "services.cli", "--version"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0 and run.stdout.startswith("biomow 0.") and "Python 3." in run.stdout


@pytest.mark.parametrize("tool", ["analyze", "embed", "evaluate"])
def test_help_does_not_load_the_network(tool):
    """--help and a usage error must not wait for torch (seconds on a small board)."""
    run = python(
        "import sys\n"
        f"from services.tools.{tool}.__main__ import parse_args\n"
        "try:\n    parse_args(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('torch loaded' if 'torch' in sys.modules else 'no torch')\n"
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip().endswith("no torch")


def test_up_says_what_robot_id_is():
    run = subprocess.run([sys.executable, "-m", "services.cli", "up", "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert "--robot-id ROBOT_ID   this robot's id: every key is under" in run.stdout


@pytest.mark.parametrize("tool", ["demo", "season", "analyze", "embed", "evaluate"])
def test_every_tool_with_a_bar_takes_no_progress(tool):
    run = subprocess.run([sys.executable, "-m", "services.cli", tool, "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert "--no-progress" in run.stdout


BAR = "from shared.entrypoint import progress_bar\nwith progress_bar(3, 'counting', 'step', off={off}) as bar:\n    bar.update(3)\n"


def _on_a_terminal(code: str) -> str:
    """stderr of ``code`` run with stderr on a pseudo-terminal."""
    leader, follower = pty.openpty()
    try:
        proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, stderr=follower, stdout=subprocess.DEVNULL, timeout=60)
        os.close(follower)
        follower = -1
        chunks = []
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # the terminal closed: all read
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        if follower != -1:
            os.close(follower)
        os.close(leader)
    assert proc.returncode == 0
    return b"".join(chunks).decode()


def test_a_bar_on_a_terminal_one_line_in_a_log_none_when_off():
    assert "\r" in _on_a_terminal(BAR.format(off=False))  # a live bar
    assert _on_a_terminal(BAR.format(off=True)) == ""  # --no-progress
    piped = python(BAR.format(off=False)).stderr
    assert piped == "counting: 3 steps ...\n"  # a log file or CI: what started, no carriage returns
    assert python(BAR.format(off=True)).stderr == ""


def test_the_first_hour_is_linked_and_names_only_commands_that_exist():
    import re

    from services.cli import COMMANDS

    docs = REPO / "docs"
    assert "docs/first-hour.md" in (REPO / "README.md").read_text()
    text = (docs / "first-hour.md").read_text()
    used = set(re.findall(r"^biomow ([a-z]+)", "\n".join(re.findall(r"```bash\n(.*?)```", text, re.S)), re.M))
    assert used and used <= set(COMMANDS) | {"--version"}, used - set(COMMANDS)
    for link in re.findall(r"\]\(([\w.-]+\.md)\)", text):
        assert (docs / link).is_file(), link


def test_the_demo_says_its_drive_is_lock_step_not_a_real_mowers():
    from services.tools.demo.options import DemoOptions
    from services.tools.demo.report import banner

    line = banner(DemoOptions(out=Path("out/demo"), step=0.2), "tcp/127.0.0.1:7447")
    assert "lock-step (0.2 m a frame" in line and "faster than a real mower" in line
