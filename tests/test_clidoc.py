"""The command-line reference docs/cli.md: generated from the argparse parsers, complete, and
checked, so that a changed flag or help text without a regenerated page fails here."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from mdcsan.cli import build_parser
from mdcsan.clidoc import WRITE_COMMAND, main, reference_markdown, subcommands

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "cli.md"


@pytest.fixture(scope="module")
def markdown() -> str:
    return reference_markdown()


def sections(text: str) -> dict[str, str]:
    """The page's ``## `` sections by heading, each its text up to the next heading."""
    parts = re.split(r"^## (.+)$", text, flags=re.MULTILINE)
    return {heading: body for heading, body in zip(parts[1::2], parts[2::2], strict=True)}


def test_committed_page_is_up_to_date(markdown):
    committed = PAGE.read_text(encoding="utf-8") if PAGE.is_file() else "(missing)"
    assert committed == markdown, (f"docs/cli.md is out of date with the command-line parsers: run "
                                   f"`{WRITE_COMMAND}` and commit the result")


def test_every_subcommand_and_option_is_documented(markdown):
    parser = build_parser()
    commands = subcommands(parser)
    assert len(commands) >= 10  # every module of mdcsan.cli.COMMAND_MODULES registers one
    found = sections(markdown)
    assert list(found) == ["mdcsan"] + [f"mdcsan {name}" for name, _, _ in commands]  # in order, each once
    assert markdown.startswith("# Command-line reference\n") and markdown.count("\n# ") == 0
    for heading, subparser in [("mdcsan", parser)] + [(f"mdcsan {name}", p) for name, p, _ in commands]:
        body = found[heading]
        assert f"usage: {heading} " in body, heading  # prog is the command, not the file that ran
        if subparser.description:
            assert " ".join(subparser.description.split()[:4]) in body, heading
        options = [option for action in subparser._actions for option in action.option_strings]
        assert "--help" in options
        for option in options:
            # the whole flag: --env must not be satisfied by --envs
            assert re.search(rf"(?<![\w-]){re.escape(option)}(?![\w-])", body), f"{heading}: {option} missing"


def test_page_is_machine_independent_markdown(markdown):
    assert markdown.count("```text\n") == len(subcommands(build_parser())) + 1
    assert markdown.endswith("```\n") and not markdown.endswith("\n\n")
    assert all(line == line.rstrip() for line in markdown.splitlines())
    assert max(len(line) for block in re.findall(r"```text\n(.*?)```", markdown, re.DOTALL)
               for line in block.splitlines()) <= 100
    usages = re.findall(r"^usage: (\S+)", markdown, re.MULTILINE)
    assert usages == ["mdcsan"] * len(usages) and len(usages) == len(subcommands(build_parser())) + 1
    leaks = [str(ROOT), sys.prefix, "__main__", "\x1b["] + [str(Path.home())] * (Path.home() != Path("/"))
    for leak in leaks:  # absolute paths, the file argparse would name as prog, colour codes
        assert leak not in markdown, leak


def test_check_fails_on_a_stale_page_and_passes_on_a_fresh_one(tmp_path, markdown, capsys):
    fresh, stale, missing = tmp_path / "fresh.md", tmp_path / "stale.md", tmp_path / "missing.md"
    assert main(["--write", str(fresh)]) == 0
    assert fresh.read_text(encoding="utf-8") == markdown
    capsys.readouterr()
    assert main(["--check", str(fresh)]) == 0
    stale.write_text(markdown.replace("--total-steps N", "--total-steps STEPS", 1), encoding="utf-8")
    assert main(["--check", str(stale)]) == 1
    err = capsys.readouterr().err
    assert f"run `python -m mdcsan.clidoc --write {stale}`" in err and "--total-steps STEPS" in err
    assert main(["--check", str(missing)]) == 1
    assert f"python -m mdcsan.clidoc --write {missing}" in capsys.readouterr().err


def test_module_checks_from_a_narrow_terminal(tmp_path, markdown):
    """``python -m mdcsan.clidoc --check``, its exit status, with COLUMNS set to 40 and run from
    another folder: the page does not depend on the terminal's width or on where it ran."""
    page = tmp_path / "cli.md"
    page.write_text(markdown, encoding="utf-8")
    env = {**os.environ, "COLUMNS": "40"}
    ok = subprocess.run([sys.executable, "-m", "mdcsan.clidoc", "--check", str(page)], cwd=tmp_path, env=env,
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    page.write_text(markdown + "\nedited by hand\n", encoding="utf-8")
    stale = subprocess.run([sys.executable, "-m", "mdcsan.clidoc", "--check", str(page)], cwd=tmp_path, env=env,
                           capture_output=True, text=True)
    assert stale.returncode == 1 and "--write" in stale.stderr
