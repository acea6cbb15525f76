"""The command line's options follow one rule across commands (README, "Commands").

``--out`` names a command's one output: a file (``OUT.h5``) or, for the commands that write several
files, a folder (``DIR``); ``--out-dir DIR`` belongs to ``batch`` alone.  Metavars come from one
vocabulary; ``--force`` and ``--set`` have the same help everywhere; ``drumflow --version`` prints
the installed version.
"""
from __future__ import annotations

import contextlib
import io
import re
from importlib.metadata import version

import pytest

from pipeline.cli.main import COMMANDS, main

OUT_FILE = {"run", "locate", "fit", "solve", "porthole"}
OUT_DIR = {"render", "demo", "report", "bench", "inspect"}
# every metavar a command may show, positional or option
VOCABULARY = {"OUT.h5", "DIR", "KEY=VALUE", "FRAMES", "CONFIG.toml", "SCENE.toml", "SCENE.toml|FRAMES",
              "MM", "PX", "HZ", "N", "S", "ADDRESS", "PEM", "STAGE", "LO", "HI"}


def help_of(argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 0
    return out.getvalue()


def usage_of(text: str) -> str:
    """The usage paragraph of a help text, on one line."""
    return " ".join(text.split("\n\n")[0].split())


def options_of(usage: str) -> dict[str, list[str]]:
    """Each option of a usage line with the metavars that follow it (none for a flag); a required
    option (shown without brackets) takes one value in every command."""
    found: dict[str, list[str]] = {}
    flat = re.sub(r"\[([^\[\]-][^\[\]]*)\]", r"\1", usage)  # [--only [STAGE ...]] -> [--only STAGE ...]
    for group in re.findall(r"\[(--?[^\[\]]+)\]", flat):
        words = group.split()
        found[words[0]] = [w for w in words[1:] if w != "..."]
    for option, metavar in re.findall(r"(--[\w-]+) (\S+)", unbracketed(usage)):
        found[option] = [metavar]
    return found


def unbracketed(usage: str) -> str:
    while re.search(r"\[[^\[\]]*\]", usage):
        usage = re.sub(r"\[[^\[\]]*\]", " ", usage)
    return usage


def positionals_of(usage: str, command: str) -> list[str]:
    rest = unbracketed(usage.split(f"drumflow {command}", 1)[1])
    rest = re.sub(r"--[\w-]+ \S+", " ", rest)  # required options and their values
    return [w for w in rest.split() if w != "..."]


@pytest.fixture(scope="module")
def helps() -> dict[str, str]:
    return {command: help_of([command, "--help"]) for command in COMMANDS}


def test_every_command_has_help(helps):
    assert set(helps) == set(COMMANDS)
    for command, text in helps.items():
        assert text.startswith(f"usage: drumflow {command}"), command


@pytest.mark.parametrize("command", COMMANDS)
def test_metavars_follow_the_rule(helps, command):
    usage = usage_of(helps[command])
    options = options_of(usage)
    for option, metavars in options.items():
        for m in metavars:
            if m.startswith("{"):  # a closed list of choices, shown as such
                continue
            assert m in VOCABULARY, f"drumflow {command} {option}: metavar {m} not in the vocabulary"
    for m in positionals_of(usage, command):
        assert m in VOCABULARY, f"drumflow {command}: positional {m} not in the vocabulary"
    if "--out" in options:
        assert command in OUT_FILE | OUT_DIR, command
        assert options["--out"] == (["OUT.h5"] if command in OUT_FILE else ["DIR"]), command
    if command in OUT_FILE:
        assert "--out OUT.h5" in usage, command
    if command in OUT_DIR:
        assert "--out DIR" in usage, command
    assert ("--out-dir" in usage) == (command == "batch"), command
    if command == "batch":
        assert options["--out-dir"] == ["DIR"]
    if "--set" in options:
        assert options["--set"] == ["KEY=VALUE"], command


def option_help(text: str, option: str) -> str:
    """The help sentence of ``option`` in a help text (its wrapped lines joined)."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = re.match(rf"\s+{re.escape(option)}(?: \S+)?(?:\s{{2,}}(.*))?$", line)
        if m:
            body = [m.group(1) or ""]
            for more in lines[i + 1:]:
                if not more.startswith(" " * 10) or more.strip().startswith("-"):
                    break
                body.append(more.strip())
            return " ".join(" ".join(body).split())
    return ""


def test_force_and_set_mean_the_same_everywhere(helps):
    forces = {c: option_help(t, "--force") for c, t in helps.items() if "--force" in t}
    sets = {c: option_help(t, "--set") for c, t in helps.items() if "--set KEY=VALUE" in t}
    assert len(forces) >= 6 and len(set(forces.values())) == 1, forces
    assert len(sets) >= 3 and len(set(sets.values())) == 1, sets
    assert all(forces.values()) and all(sets.values())


def test_version_prints_the_package_version():
    assert help_of(["--version"]).strip() == f"drumflow {version('drumflow')}"


def test_old_spellings_still_parse():
    from pipeline.cli.main import build_parser

    args = build_parser("batch").parse_args(["batch", "a.toml", "--out-dir", "o", "--force"])
    assert args.out_dir == "o" and args.force
    args = build_parser("solve").parse_args(["solve", "c.toml", "--out", "x.h5", "--set", "a.b=1"])
    assert args.out == "x.h5" and args.overrides == ["a.b=1"]
