"""Docs are tested like code (issue 35 item 1): every command of README.md, docs/*.md and ``--help`` parses, and is run or marked.

Each command is parsed by its own parser without running; then it is run here (a fast one: a
refusal, ``--print-config``, ``certs``), run by the test the registry names (tests/docs_registry.py),
or said there why no test runs it — or it sits in a block marked ``hardware``. A command added to a
page or a ``--help`` without any of these fails here (docs/layout.md, "Docs are tested").
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.docs_commands import (
    FRAGMENT, HARDWARE, MENTION, PRINT_CONFIG, Command, commands_in, doc_commands, help_commands, node_file, parse,
)
from tests.docs_registry import BY_TEST, NOT_RUN, RUN_HERE
from tests.harness import REPO


@pytest.fixture(scope="module")
def commands() -> list[Command]:
    found = doc_commands() + help_commands()
    assert len(found) > 50  # the extraction found the pages' commands
    return found


def _synopsis(c: Command) -> bool:
    """A usage line (``biomow analyze DIR... --out DIR [--k 10]``): parsed with its brackets dropped, never run."""
    return any(w.startswith("[") for w in c.words)


def _needs_entry(c: Command) -> bool:
    """Whether the registry must say where ``c`` runs: not a hardware block's, a synopsis, a bare name, a service's --set example."""
    return not ({HARDWARE, MENTION, PRINT_CONFIG} & c.marks) and not _synopsis(c)


def _runs_here(c: Command) -> bool:
    return PRINT_CONFIG in c.marks or (c.form in RUN_HERE and _needs_entry(c))


def test_every_command_parses(commands):
    """Its sub-command exists and takes its flags; a script exists and has each flag it is given."""
    failed = []
    from services.cli import COMMANDS

    for c in commands:
        words = [w.strip("[]") for w in c.words if w.strip("[]")]
        if MENTION in c.marks:
            if words[1] not in COMMANDS:
                failed.append(f"{c.where}: {c.text}\n    no such command")
        elif FRAGMENT in c.marks:
            continue  # an option's example, without the arguments the command needs: run below or registered
        elif words[0] == "biomow":
            code, said = parse(words)
            if code:
                failed.append(f"{c.where}: {c.text}\n    exit {code}: {said.strip().splitlines()[-1] if said.strip() else ''}")
        elif words[0] in {"python", "python3"} and words[1] != "-":
            script = REPO / words[1]
            flags = [w.split("=")[0] for w in words[2:] if w.startswith("--")]
            if not script.is_file() or any(f'"{flag}"' not in script.read_text() for flag in flags):
                failed.append(f"{c.where}: {c.text}\n    no {script} or it takes no {flags}")
    assert not failed, "\n".join(failed)


def test_every_command_is_run_or_marked_and_in_one_table_only(commands):
    tables = [set(RUN_HERE), set(BY_TEST), set(NOT_RUN)]
    assert not (tables[0] & tables[1] or tables[0] & tables[2] or tables[1] & tables[2])
    missing = sorted({f"{c.form!r}  ({c.where}: {c.text.splitlines()[0]})" for c in commands
                      if _needs_entry(c) and c.form not in set().union(*tables)})
    assert not missing, ("commands no test runs: run them in tests/test_docs_commands.py (RUN_HERE), name the test "
                         "that runs them (BY_TEST), say why none does (NOT_RUN), or mark their block ```bash hardware:\n"
                         + "\n".join(missing))


def test_no_entry_outlives_its_command(commands):
    used = {c.form for c in commands if _needs_entry(c)}
    stale = sorted((set(RUN_HERE) | set(BY_TEST) | set(NOT_RUN)) - used)
    assert not stale, f"registry entries no doc or --help shows any more: {stale}"


@pytest.mark.parametrize("form, node", sorted(BY_TEST.items()), ids=sorted(BY_TEST))
def test_the_named_test_exists_and_runs_that_command(form, node):
    path = node_file(node)
    assert path is not None, f"{node} (for {form!r}) is no test"
    words = form.split()
    name = words[1]
    text = path.read_text()
    assert re.search(rf"""["'/.]{re.escape(name)}\b|\b{re.escape(name)}_cli\b|services\.tools\.{name}\b|services\.{name}\b""", text), \
        f"{node} never mentions {name}"


def _remap(word: str, tmp: Path) -> str:
    """A path of the page under ``tmp``: /etc/biomow/… there, and a lone ``...`` is the credentials folder the page uses."""
    if word == "...":
        word = "/etc/biomow/credentials"
    return str(tmp / word.lstrip("/")) if word.startswith("/etc/biomow") else word


def test_the_commands_run_here_exit_as_registered(commands, tmp_path, monkeypatch, capsys):
    """In page order, in a scratch folder (configs/ linked in): the certs commands build on each other as a reader's do."""
    from services.cli import main

    (tmp_path / "configs").symlink_to(REPO / "configs")
    monkeypatch.chdir(tmp_path)
    ran, wrong = set(), []
    for c in filter(_runs_here, commands):
        argv = [_remap(w, tmp_path) for w in c.words[1:]]
        if PRINT_CONFIG in c.marks:  # a service option's example: the settings it makes, checked and printed
            argv.append("--print-config")
        try:
            code = main(argv)
        except SystemExit as exc:
            code = int(exc.code or 0)
        said = capsys.readouterr()
        ran.add(c.form)
        expected = RUN_HERE.get(c.form, 0)
        if code != expected or (code == 2 and not said.err.startswith(f"biomow {c.words[1]}")):
            wrong.append(f"{c.where}: {c.text}\n    exit {code}, expected {expected}: {said.err.strip()[-300:]}")
    assert not wrong, "\n".join(wrong)
    assert set(RUN_HERE) <= ran and any(PRINT_CONFIG in c.marks for c in commands)


def test_the_first_hours_python_compiles_and_imports_what_it_uses(commands):
    (snippet,) = [c for c in commands if c.form == "python -"]
    body = snippet.text.split("\n", 1)[1].rsplit("\n", 1)[0]
    tree = ast.parse(body)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = __import__(node.module, fromlist=["_"])
            for alias in node.names:
                assert hasattr(module, alias.name), f"{node.module} has no {alias.name}"


def test_blocks_give_their_commands_and_not_their_output():
    body = ("$ biomow evaluate --patrol p/ --frames f/ \\\n    --out e.csv\nbiomow evaluate: mode=frozen: 15 frames\n"
            "$ biomow season --out s  # short\n")
    found = list(commands_in(body, [], "page.md"))
    assert [c.form for c in found] == ["biomow evaluate --frames --out --patrol", "biomow season --out"]
    assert found[0].where == "page.md:2"
    plain = list(commands_in("biomow demo: plants preserved 99.5 %\n  patrol σ_D = 6.4\n", [], "p.md"))
    assert plain == []  # a sample output block
    marked = list(commands_in("sudo systemctl enable --now biomow.target\n", ["bash", HARDWARE], "p.md"))
    assert marked and HARDWARE in marked[0].marks and not _needs_entry(marked[0])
    assert list(commands_in("biomow demo --out x\n", ["toml"], "p.md")) == []


def test_a_new_flag_or_a_misspelt_one_is_caught():
    (new,) = commands_in("biomow season --weeks 3 --out s --seed 2\n", ["bash"], "p.md")
    assert new.form == "biomow season --out --seed --weeks" and new.form not in BY_TEST  # needs an entry
    code, said = parse(["biomow", "season", "--weeks", "3", "--out", "s", "--frobnicate"])
    assert code == 2 and "unrecognized arguments: --frobnicate" in said
    assert parse(["biomow", "nope"])[0] == 2
