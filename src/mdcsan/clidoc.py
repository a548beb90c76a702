"""The command-line reference, ``docs/cli.md``, rendered from the argparse parsers of
:func:`mdcsan.cli.build_parser` themselves: ``mdcsan --help``, then each subcommand's description
and full ``--help`` text, in the order the subcommands are registered.

``python -m mdcsan.clidoc --write docs/cli.md`` writes the page; ``--check docs/cli.md`` exits 1
when the page differs from what the parsers give now (``tests/test_clidoc.py`` does the same).
The help is formatted at a fixed width, without colour, under a fixed ``prog``, so the page is the
same whatever the terminal, the working folder or the way the module was started."""

from __future__ import annotations

import argparse
import difflib
import functools
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import cast

from .cli import build_parser

#: the width the help texts are formatted at, whatever the terminal's (``COLUMNS``)
WIDTH = 100
#: the command that writes the page, named on it and in the messages of ``--check``
WRITE_COMMAND = "python -m mdcsan.clidoc --write docs/cli.md"
TITLE = "# Command-line reference"
INTRO = (f"This page is generated from the command's argparse parsers by `{WRITE_COMMAND}` and checked "
         "by a test (`tests/test_clidoc.py`), which fails when it is out of date: do not edit it by hand.")

_CODE_SPAN = re.compile(r"(`+)(.+?)\1")
#: what Markdown could read as an escape, emphasis or a link; an underscore inside a word cannot be
_MARKDOWN_SPECIAL = re.compile(r"[\\*\[\]]|(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])")


def subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser, str | None]]:
    """The subcommands of ``parser`` in the order they were registered: each one's name, parser
    and one-line help (``None`` where it was registered without one); an alias is not listed
    again."""
    found: list[tuple[str, argparse.ArgumentParser, str | None]] = []
    for action in parser._actions:
        if not isinstance(action, argparse._SubParsersAction):
            continue
        helps = {choice.dest: choice.help for choice in action._get_subactions()}
        seen: set[int] = set()
        for name, subparser in action.choices.items():
            if id(subparser) not in seen:
                seen.add(id(subparser))
                found.append((name, subparser, helps.get(name)))
    return found


def fixed_help(parser: argparse.ArgumentParser, prog: str) -> str:
    """``parser``'s ``--help`` text as ``prog``, formatted at :data:`WIDTH` columns without colour
    and without trailing spaces, ending in one newline. Changes only the formatting settings of
    ``parser`` (a parser built for the page), not what it parses."""
    parser.prog = prog
    formatter = cast(type[argparse.HelpFormatter], parser.formatter_class)
    parser.formatter_class = functools.partial(formatter, width=WIDTH)
    parser.color = False  # type: ignore[attr-defined]  # Python 3.14's coloured help, off
    text = parser.format_help()
    return "\n".join(line.rstrip() for line in text.strip("\n").splitlines()) + "\n"


def markdown_text(text: str) -> str:
    """``text`` (a description) as one Markdown paragraph: its whitespace collapsed as argparse
    does, the characters Markdown would read as emphasis, links or HTML escaped outside the
    `code spans` it has."""
    text = " ".join(text.split())
    parts: list[str] = []
    last = 0
    for span in _CODE_SPAN.finditer(text):
        parts.append(_escape(text[last:span.start()]))
        parts.append(span.group(0))
        last = span.end()
    parts.append(_escape(text[last:]))
    return "".join(parts)


def _escape(text: str) -> str:
    """``text`` (no code span) with backslashes, asterisks, brackets and word-edge underscores
    escaped, and ``&`` and ``<`` as entities, so Markdown shows it as written."""
    text = _MARKDOWN_SPECIAL.sub(lambda m: "\\" + m.group(0), text)
    return text.replace("&", "&amp;").replace("<", "&lt;")


def _fenced(text: str) -> str:
    """``text`` in a ```text fenced block, the fence longer than any run of backticks in it."""
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}text\n{text}{fence}"


def _sections(parser: argparse.ArgumentParser) -> Iterator[tuple[str, str | None, str]]:
    """(heading, description, help text) of the top-level command, then of each subcommand."""
    yield "mdcsan", parser.description, fixed_help(parser, "mdcsan")
    for name, subparser, short_help in subcommands(parser):
        yield f"mdcsan {name}", subparser.description or short_help, fixed_help(subparser, f"mdcsan {name}")


def reference_markdown() -> str:
    """The Markdown of ``docs/cli.md``: the title, a sentence on how the page is made, then a
    ``## mdcsan`` section with ``mdcsan --help`` and one ``## mdcsan NAME`` section per
    subcommand, in the order registered, with its description and its ``--help`` text in a
    ```text block. Builds a fresh parser with :func:`mdcsan.cli.build_parser`."""
    blocks = [TITLE, INTRO]
    for heading, description, help_text in _sections(build_parser()):
        blocks.append(f"## {heading}")
        if description:
            blocks.append(markdown_text(description))
        blocks.append(_fenced(help_text))
    return "\n\n".join(blocks) + "\n"


def check(path: Path) -> str | None:
    """``None`` when ``path`` holds :func:`reference_markdown` (line endings aside), else a
    message saying how it differs and which command brings it up to date."""
    expected = reference_markdown()
    command = f"python -m mdcsan.clidoc --write {path}"
    try:
        actual = path.read_text(encoding="utf-8").replace("\r\n", "\n")
    except OSError as err:
        return f"{path} cannot be read ({err.strerror or err}): run `{command}` to write it"
    if actual == expected:
        return None
    diff = list(difflib.unified_diff(actual.splitlines(), expected.splitlines(), f"{path} (committed)",
                                     f"{path} (from the parsers)", lineterm="", n=1))
    shown = "\n".join(diff[:40]) + ("\n..." if len(diff) > 40 else "")
    return (f"{path} is out of date with the command-line parsers: run `{command}` and commit the result\n"
            f"{shown}")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mdcsan.clidoc --write PATH | --check PATH``; returns the exit status: 0, or 1
    when ``--check`` finds ``PATH`` missing or out of date."""
    parser = argparse.ArgumentParser(
        prog="python -m mdcsan.clidoc",
        description="Write or check the Markdown command-line reference generated from mdcsan's argparse parsers.")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", type=Path, metavar="PATH", help="write the reference to PATH")
    mode.add_argument("--check", type=Path, metavar="PATH",
                      help="exit 1, saying what to run, when PATH differs from the reference")
    args = parser.parse_args(argv)
    if args.write is not None:
        text = reference_markdown()
        args.write.parent.mkdir(parents=True, exist_ok=True)
        with open(args.write, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        print(f"wrote {args.write} ({len(text.encode('utf-8'))} bytes)")
        return 0
    problem = check(args.check)
    if problem is not None:
        print(problem, file=sys.stderr)
        return 1
    print(f"{args.check} is up to date")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
