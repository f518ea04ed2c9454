"""MkDocs hook: the site's command-line reference (reference/cli.md), generated at build time from
the argparse parsers themselves (`offboard.cli.build_parser`, `sitl.cli.command_parsers`), so the
page is each command's `--help` and cannot drift from it.

Configured in mkdocs.yml (`hooks:`); `render()` is also what tests/test_docs.py checks.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator

#: the width the help text is wrapped to on the page (argparse reads COLUMNS)
COLUMNS = 100
PAGE = "reference/cli.md"

INTRO = """\
# Command line

Every command's `--help`, generated from the parsers when the site is built. Units are SI
(metres, seconds, newtons, N·m, radians unless a flag says degrees); exit codes: 0 success,
1 a run or check that failed, 2 bad input, 3 link, 4 command refused, 5 failsafe, 6 pilot
takeover, 70 internal error, 130 interrupted.
"""


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """A parser's subcommands by name, in the order they were added."""
    out: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out.update(action.choices)
    return out


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command line of the project by its command words: "offboard", "offboard sim", ...,
    "sitl", "sitl bench", "sitl replay"."""
    from offboard.cli import build_parser
    from sitl.cli import command_parsers as sitl_parsers

    main = build_parser()
    out = {"offboard": main}
    out.update({f"offboard {name}": sub for name, sub in _subparsers(main).items()})
    out.update(sitl_parsers())
    return out


def _help(parser: argparse.ArgumentParser) -> str:
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(COLUMNS)
    try:
        return parser.format_help()
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def _sections() -> Iterator[str]:
    for command, parser in command_parsers().items():
        yield f"## `{command}`\n\n```text\n{_help(parser).rstrip()}\n```\n"


def render() -> str:
    """The whole page (Markdown)."""
    return INTRO + "\n" + "\n".join(_sections())


def on_files(files, config):
    """Add the generated page to the site's files (MkDocs >= 1.6)."""
    from mkdocs.structure.files import File

    files.append(File.generated(config, PAGE, content=render()))
    return files
