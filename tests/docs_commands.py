"""The commands the docs and ``--help`` show, found and parsed without running them (docs/layout.md, "Docs are tested").

A command is a line of a fenced block in README.md or docs/*.md (``$ `` marks the commands of a
block that also shows output; a line ``biomow NAME: ...`` is output), with its ``\\`` continuation
lines and its heredoc, or an example in a ``biomow`` command's ``--help`` (its description and
epilog: an indented line or a backquoted span starting ``biomow``; an option's ``e.g. --set K=V``).
A command's *form* is its program, sub-command and flags, with each ``--set`` key: two commands of
one form take the same code path, whatever their paths and values.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import re
import shlex
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

from tests.harness import REPO

#: Languages whose blocks are code or files, never commands.
NOT_COMMANDS = {"python", "toml", "json", "json5", "yaml", "ini", "text", "csv", "svg"}
#: First words that make a line of a block without a language (or of any block) a command.
PROGRAMS = {"biomow", "python", "python3", "./dev", "sudo", "git", "echo", ".", "for", "cd", "mosquitto", "zenohd"}
#: The word in a block's info string that marks its commands as needing a robot, a device, root or a user's own files.
HARDWARE = "hardware"
#: Marks of ``--help`` examples: a command's bare name, an option's ``--set`` example (of a service: run with --print-config).
MENTION, FRAGMENT, PRINT_CONFIG = "mention", "fragment", "print-config"

FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```", re.S | re.M)


@dataclass(frozen=True)
class Command:
    """One command as a reader sees it: where it is, its text (continuations joined), its block's marks."""

    where: str
    text: str
    marks: frozenset[str] = frozenset()

    @property
    def words(self) -> list[str]:
        """The command's words as the shell splits them (comments dropped; a heredoc's body is not a word)."""
        return shlex.split(self.text.split("\n", 1)[0].replace("…", "..."), comments=True)

    @property
    def form(self) -> str:
        return form_of(self.words)


def form_of(words: list[str]) -> str:
    """``biomow evaluate --frames --out --patrol --set=density.tau.share``: program, sub-commands, sorted flags."""
    if not words:
        return ""
    head = [words[0]]
    rest = words[1:]
    if words[0] == "biomow" and rest and not rest[0].startswith("-"):
        head.append(rest.pop(0))
        if head[1] in {"record", "certs", "bridge"} and rest and not rest[0].startswith("-"):
            head.append(rest.pop(0))
    elif words[0] in {"python", "python3"} and rest:
        head.append(rest.pop(0))
    elif words[0] not in {"biomow", "python", "python3"}:
        return words[0]  # another program's flags are its own business
    flags = set()
    for i, word in enumerate(rest):
        if word.startswith("--") or re.fullmatch(r"-[a-zA-Z]", word):
            flag = word.split("=", 1)[0]
            if flag == "--set" and i + 1 < len(rest):
                flag = f"--set={rest[i + 1].split('=', 1)[0]}"
            flags.add(flag)
    return " ".join(head + sorted(flags))


def doc_files() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def blocks(path: Path) -> Iterator[tuple[int, list[str], str]]:
    """(line number of the fence, info-string words, body) of each fenced block."""
    text = path.read_text()
    for m in FENCE.finditer(text):
        yield text[: m.start()].count("\n") + 1, m.group(1).split(), m.group(2)


def _is_output(line: str) -> bool:
    return bool(re.match(r"biomow [\w-]+:", line))


def commands_in(body: str, info: list[str], page: str, fence: int = 1) -> Iterator[Command]:
    """The commands of one block's body (see the module's docstring), each where ``page:line`` (the fence on line ``fence``)."""
    language = info[0] if info else ""
    if language in NOT_COMMANDS:
        return
    marks = frozenset(info[1:])
    lines = body.splitlines()
    prompted = any(line.startswith("$ ") for line in lines)
    i = 0
    while i < len(lines):
        start, line = i, lines[i].strip()
        i += 1
        if prompted:
            if not line.startswith("$ "):
                continue
            line = line[2:]
        if not line or line.startswith("#") or _is_output(line):
            continue
        if not prompted and line.split()[0] not in PROGRAMS and language not in {"bash", "sh", "shell"}:
            continue
        while line.endswith("\\") and i < len(lines):
            line = line[:-1].rstrip() + " " + lines[i].strip().removeprefix("> ")
            i += 1
        heredoc = re.search(r"<<-?'?(\w+)'?", line)
        if heredoc:
            end = next((j for j in range(i, len(lines)) if lines[j].strip() == heredoc.group(1)), len(lines) - 1)
            line = "\n".join([line, *lines[i:end + 1]])
            i = end + 1
        yield Command(f"{page}:{fence + start + 1}", line, marks)


def doc_commands() -> list[Command]:
    """Every command of README.md and docs/*.md."""
    found = []
    for path in doc_files():
        name = path.relative_to(REPO).as_posix()
        for line, info, body in blocks(path):
            found += commands_in(body, info, name, line)
    return found


class _Parsed(BaseException):  # not an Exception: no command's error handling may swallow it
    def __init__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace | None) -> None:
        super().__init__(parser.prog)
        self.parser, self.namespace = parser, namespace


def _cli(name: str):
    from services.cli import COMMANDS

    return importlib.import_module(COMMANDS[name][0]).cli


def parse(words: list[str]) -> tuple[int, str]:
    """Give a ``biomow`` command's arguments to its parser only: (0, '') when they are accepted, else (exit code, what it said).

    The command's ``cli`` runs up to its parser's ``parse_args``, which parses and then stops it: no
    setting is loaded, no file read, nothing opened.
    """
    from services.cli import COMMANDS

    assert words[0] == "biomow", words
    if len(words) < 2 or words[1] in {"--version", "-V", "--help", "-h"}:
        return 0, ""
    if words[1] not in COMMANDS:
        return 2, f"no command {words[1]!r}"
    original = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        raise _Parsed(self, original(self, args, namespace))

    said = io.StringIO()
    with mock.patch.object(argparse.ArgumentParser, "parse_args", parse_args), contextlib.redirect_stderr(said), \
            contextlib.redirect_stdout(io.StringIO()):
        try:
            code = _cli(words[1])(words[2:])
        except _Parsed:
            return 0, ""
        except SystemExit as exc:
            return int(exc.code or 0), said.getvalue()
    return code, said.getvalue() or "its cli returned before parsing"


def parsers(name: str) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """(``biomow NAME [SUB]``, parser) of one command and of each of its sub-commands, built but not run."""

    def stop(self, args=None, namespace=None):
        raise _Parsed(self, None)

    argv = ["openmower"] if name == "bridge" else []
    with mock.patch.object(argparse.ArgumentParser, "parse_args", stop), contextlib.redirect_stdout(io.StringIO()):
        try:
            _cli(name)(argv)
        except _Parsed as caught:
            parser = caught.parser
        else:
            raise AssertionError(f"biomow {name} never reached its parser")
    todo = [(f"biomow {name}" + (" openmower" if argv else ""), parser)]
    while todo:
        label, p = todo.pop()
        yield label, p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                todo += [(f"{label} {sub}", child) for sub, child in action.choices.items()]


def _help_examples(label: str, text: str) -> Iterator[str]:
    """``biomow ...`` examples in a description or epilog: indented lines (with continuations) and backquoted spans."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith(" ") and line.strip().startswith("biomow ") and not _is_output(line.strip()):
            command = line.strip()
            while command.endswith("\\") and i + 1 < len(lines):
                i += 1
                command = command[:-1].rstrip() + " " + lines[i].strip()
            yield command
    yield from (span for span in re.findall(r"`(biomow [^`]+)`", " ".join(text.split())))


def help_commands() -> list[Command]:
    """Every example of every ``biomow`` command's ``--help``."""
    from services.cli import COMMANDS

    found = []
    for name in COMMANDS:
        for label, parser in parsers(name):
            for text in (parser.description or "", parser.epilog or ""):
                for example in _help_examples(label, text):
                    bare = form_of(shlex.split(example)) == example
                    found.append(Command(f"{label} --help", example, frozenset({MENTION} if bare else ())))
            service = any("--print-config" in action.option_strings for action in parser._actions)
            for action in parser._actions:
                for span in re.findall(r"`(biomow [^`]+)`", action.help or ""):
                    bare = form_of(shlex.split(span)) == span
                    found.append(Command(f"{label} --help ({action.dest})", span, frozenset({MENTION} if bare else ())))
                for sets in re.findall(r"e\.g\. ((?:--set \S+?=\S+?(?:,| or,?| |$)+)+)", action.help or ""):
                    pairs = re.findall(r"--set (\S+?=[^\s,]+)", sets)
                    found.append(Command(f"{label} --help ({action.dest})", " ".join([label, *(f"--set {p}" for p in pairs)]),
                                         frozenset({FRAGMENT, PRINT_CONFIG} if service else {FRAGMENT})))
    return found


def node_file(node: str) -> Path | None:
    """The file of a ``tests/test_x.py::test_name`` node id when the file defines that test, else None."""
    file, _, name = node.partition("::")
    path = REPO / file
    if not path.is_file() or not re.search(rf"^(async )?def {re.escape(name.split('[')[0])}\(", path.read_text(), re.M):
        return None
    return path
