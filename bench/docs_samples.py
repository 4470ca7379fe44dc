"""The sample outputs of the docs, written from real runs at the settings each page shows (issue 35 item 1).

A sample is a fenced block whose info string is ``console sample=NAME``. This runs what the page
tells a reader to run (the setup it shows first, e.g. first-hour's lawn folders), takes the lines
of the output the page shows, and writes them into that block; ``$ `` lines give the command.
The tests compare each block's *skeleton* (numbers and paths left out, runs of spaces and dashes
made one) with the skeleton of what the program prints now (:func:`skeleton`), so a block whose
lines or fields drift from the program's output fails a test, its noisy numbers never do.

Run from the repository root: ``python bench/docs_samples.py`` (all, about 6 minutes on 2 cores:
the full demo is 3 of them) or ``python bench/docs_samples.py first-hour-demo analysis-evaluate``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BLOCK = r"^```console sample={name}\n(.*?)^```"


def demo_summary(lines: list[str]) -> list[str]:
    """The demo's summary: from its ``plants preserved`` line to the end."""
    start = next(i for i, line in enumerate(lines) if line.startswith("biomow demo: plants preserved"))
    return lines[start:]


def table(lines: list[str]) -> list[str]:
    """An analysis table alone: its header, its rule and its rows."""
    start = next(i for i, line in enumerate(lines) if line.startswith("dataset "))
    end = next((i for i in range(start + 2, len(lines)) if not re.match(r"\S+\s+\d", lines[i])), len(lines))
    return lines[start:end]


def summary_lines(tool: str) -> Callable[[list[str]], list[str]]:
    """A tool's own lines (``biomow TOOL: ...``)."""
    return lambda lines: [line for line in lines if line.startswith(f"biomow {tool}:")]


def everything(lines: list[str]) -> list[str]:
    return lines


@dataclass(frozen=True)
class Sample:
    """One sample block: its page, what a reader runs first, the command, the output lines the page shows.

    Attributes:
        setup: what the page has a reader run before (``page:python``: the page's python block or
            heredoc that makes these folders), not shown in the block.
        prompt: the block shows the command as a ``$ `` line above its output.
        checked_by: the test that compares the block's skeleton with the program's output.
    """

    page: str
    command: str
    select: Callable[[list[str]], list[str]]
    checked_by: str
    setup: tuple[str, ...] = ()
    prompt: bool = False


FIRST_HOUR_LAWN = "docs/first-hour.md:out/first/lawn"
SAMPLES: dict[str, Sample] = {
    "readme-demo": Sample("README.md", "biomow demo --out out/demo", demo_summary,
                          "tests/test_demo.py::test_the_docs_demo_samples_have_the_shape_of_its_output"),
    "first-hour-demo": Sample("docs/first-hour.md", "biomow demo --mow 300 --out out/first/demo", demo_summary,
                              "tests/test_demo.py::test_the_docs_demo_samples_have_the_shape_of_its_output"),
    "first-hour-analyze": Sample("docs/first-hour.md", "biomow analyze out/first/lawn/patrol out/first/lawn/meadow --out out/first/analysis",
                                 table, "tests/test_docs_samples.py::test_the_first_hours_table_has_the_shape_analyze_prints",
                                 setup=(FIRST_HOUR_LAWN,)),
    "analysis-analyze": Sample("docs/analysis.md", "biomow analyze /tmp/anademo/grass-only /tmp/anademo/few-plants /tmp/anademo/mixed "
                               "/tmp/anademo/meadow --out /tmp/anademo/out --scores /tmp/anademo/scores.csv", everything,
                               "tests/test_analyze.py::test_the_analysis_pages_sample_has_the_shape_of_its_output",
                               setup=("docs/analysis.md:/tmp/anademo",), prompt=True),
    "analysis-evaluate": Sample("docs/analysis.md", "biomow evaluate --patrol out/first/lawn/patrol --frames out/first/lawn/drive "
                                "--out out/first/eval", summary_lines("evaluate"),
                                "tests/test_offline_tools.py::test_evaluate_spares_the_flowery_frames",
                                setup=(FIRST_HOUR_LAWN,), prompt=True),
}


def skeleton(lines: list[str]) -> list[str]:
    """What a block shows without what changes from run to run: each line with its numbers and paths as ``#`` and ``PATH``.

    Commands (``$ ``) and elisions (``...``) are left out; runs of spaces and of dashes become one;
    a table row (a name, then numbers) is ``NAME # # ...``, and rows in a row are one.
    """
    out: list[str] = []
    for line in lines:
        if line.startswith("$ ") or line.strip() in {"...", "…"} or not line.strip():
            continue
        line = re.sub(r"[^\s,;()]*/[^\s,;()]*[^\s,;():]", "PATH", line)
        line = re.sub(r"@[0-9a-f]{8,}\b", "@HASH", line)  # a weights hash
        line = re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", line)
        line = re.sub(r"-{2,}", "--", re.sub(r"\s+", " ", line)).strip()
        if re.fullmatch(r"\S+( #)+", line) and not line.startswith("--"):
            line = "NAME" + line[line.index(" "):]
        if not out or out[-1] != line or not line.startswith("NAME"):
            out.append(line)
    return out


def block_of(page: str, name: str) -> list[str]:
    """The lines of sample ``name`` on ``page`` (relative to the repository root)."""
    m = re.search(BLOCK.format(name=re.escape(name)), (ROOT / page).read_text(), re.S | re.M)
    if m is None:
        raise LookupError(f"{page} has no ```console sample={name} block")
    return m.group(1).splitlines()


def names_on_pages() -> dict[str, str]:
    """Every sample block of README.md and docs/*.md: name → page."""
    found = {}
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for name in re.findall(r"^```console sample=(\S+)", path.read_text(), re.M):
            found[name] = path.relative_to(ROOT).as_posix()
    return found


def _write_block(page: str, name: str, lines: list[str]) -> None:
    path = ROOT / page
    text = path.read_text()
    m = re.search(BLOCK.format(name=re.escape(name)), text, re.S | re.M)
    if m is None:
        raise LookupError(f"{page} has no ```console sample={name} block")
    path.write_text(text[: m.start(1)] + "".join(f"{line}\n" for line in lines) + text[m.end(1):])


def _page_code(where: str) -> str:
    """The shell line that runs the page's python that mentions ``where``'s text (a heredoc or a python block)."""
    page, marker = where.split(":", 1)
    text = (ROOT / page).read_text()
    heredoc = re.search(r"^(python - <<'EOF'\n.*?^EOF)$", text, re.S | re.M)
    if heredoc and marker in heredoc.group(1):
        return heredoc.group(1)
    block = next(b for b in re.findall(r"^```python\n(.*?)^```", text, re.S | re.M) if marker in b)
    return "python - <<'EOF'\n" + block + "EOF"


def _run(line: str, env: dict[str, str]) -> str:
    print(f"$ {line.splitlines()[0]}", file=sys.stderr, flush=True)
    run = subprocess.run(["bash", "-c", line], cwd=ROOT, env=env, capture_output=True, text=True)
    if run.returncode:
        raise SystemExit(f"{line.splitlines()[0]}: exit {run.returncode}\n{run.stderr[-2000:]}")
    return run.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help=f"samples to write (default all: {', '.join(SAMPLES)})")
    args = parser.parse_args(argv)
    unknown = set(args.names) - set(SAMPLES)
    if unknown:
        parser.error(f"unknown samples {sorted(unknown)}; known: {', '.join(SAMPLES)}")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}", "PYTHONPATH": str(ROOT)}
    done: set[str] = set()
    for name in args.names or list(SAMPLES):
        sample = SAMPLES[name]
        for where in sample.setup:
            if where not in done:
                _run(_page_code(where), env)
                done.add(where)
        lines = sample.select(_run(sample.command, env).splitlines())
        _write_block(sample.page, name, ([f"$ {sample.command}"] if sample.prompt else []) + lines)
        print(f"wrote {name} into {sample.page} ({len(lines)} lines)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
