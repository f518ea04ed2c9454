"""The documentation against the code: every `offboard ...` / `sitl ...` command the README and the
site's pages show is parsed by the real argparse parsers (so a doc cannot name a subcommand or a
flag that does not exist), the site's generated CLI reference covers every parser, the bundled
missions the docs list are the ones the package holds, and no command the docs show, nor any
default output path, writes into the repository's docs/ folder."""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import re
import shlex
from pathlib import Path

from offboard.mission import bundled_mission_names

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = (ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md")))
#: fenced blocks whose lines are shell commands (others: toml, python, json, and text for output)
SHELL_LANGS = {"", "bash", "sh", "shell", "console"}
#: commands a page may already name although the parser does not have them yet, each with who
#: adds it; test_not_yet_commands_are_still_missing fails as soon as one exists, so the entry
#: goes when the command lands
NOT_YET: dict[str, str] = {}
#: the Quickstart commands, which the front page must keep exactly
QUICKSTART = ("pip install -e . && offboard sim", 'pip install -e ".[test]" && pytest')
FENCE = re.compile(r"^```([A-Za-z0-9_+-]*)[^\n]*\n(.*?)^```", re.M | re.S)
SEPARATORS = {"&&", "||", ";", "|", "&"}
#: a line that runs `offboard` or `sitl` (first, after env assignments, or after a separator)
COMMAND_LINE = re.compile(r"(^|&&|;|\||&)\s*([A-Z_][A-Z0-9_]*=\S+\s+)*(offboard|sitl)(\s|$)")


def _hook():
    spec = importlib.util.spec_from_file_location(
        "cli_reference", ROOT / "docs" / "hooks" / "cli_reference.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


HOOK = _hook()
PARSERS: dict[str, argparse.ArgumentParser] = HOOK.command_parsers()
for _p in PARSERS.values():  # a doc must spell each option out: no abbreviations (`--gri` for `--grid`)
    _p.allow_abbrev = False


def code_blocks(text: str) -> list[str]:
    """The bodies of the fenced shell blocks of a Markdown text."""
    return [body for lang, body in FENCE.findall(text) if lang.lower() in SHELL_LANGS]


def shell_commands(block: str) -> list[list[str]]:
    """The `offboard` / `sitl` command lines of a shell block, as argv lists (line continuations
    joined, comments and `$ ` prompts dropped, split at &&, ||, ;, | and &, env assignments
    skipped)."""
    out: list[list[str]] = []
    for line in block.replace("\\\n", " ").splitlines():
        line = line.strip()
        if line.startswith("$ "):
            line = line[2:]
        if not COMMAND_LINE.search(line):
            continue
        lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lex.whitespace_split = True
        lex.commenters = "#"
        segment: list[str] = []
        for tok in [*lex, ";"]:
            if tok in SEPARATORS:
                while segment and re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", segment[0]):
                    segment.pop(0)
                if segment and segment[0] in ("offboard", "sitl") and not _is_output(segment):
                    out.append(segment)
                segment = []
            else:
                segment.append(tok)
    return out


def _is_output(words: list[str]) -> bool:
    """A quoted output line (`sitl bench: profile ...`, `offboard run: error: ...`), not a command."""
    return any(w.endswith(":") for w in words[:2])


def parser_for(argv: list[str]) -> tuple[str, argparse.ArgumentParser, list[str]]:
    """(command, its parser, the arguments after the command words) for an argv."""
    if argv[0] == "sitl" and len(argv) > 1 and f"sitl {argv[1]}" in PARSERS:
        return f"sitl {argv[1]}", PARSERS[f"sitl {argv[1]}"], argv[2:]
    return argv[0], PARSERS[argv[0]], argv[1:]


def parse_error(argv: list[str]) -> str | None:
    """None when the real parser accepts `argv` (a `--help` counts as accepted), else its error."""
    _command, parser, rest = parser_for(argv)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(rest)
    except SystemExit as exc:
        if exc.code not in (0, None):
            return err.getvalue().strip().splitlines()[-1]
    return None


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def inline_error(span: str) -> str | None:
    """The weaker check for commands named in prose or tables (`offboard run --connect URL
    --mission FILE|autopilot [--arm]`, with placeholders): the subcommand exists and every
    -flag is one of its options. None when both hold."""
    words = [w for tok in span.replace("\\|", "|").split() for w in re.sub(r"[\[\]()]", " ", tok).split()]
    if words[0] == "sitl":
        command = f"sitl {words[1]}" if len(words) > 1 and f"sitl {words[1]}" in PARSERS else "sitl"
        commands = [command]
    elif len(words) > 1 and not words[1].startswith("-"):
        commands = [f"offboard {w}" for w in words[1].split("|")]
    else:
        commands = ["offboard"]
    for command in commands:
        if command in NOT_YET:
            continue
        if command not in PARSERS:
            return f"{command}: no such command"
        known = _options(PARSERS[command]) | _options(PARSERS[command.split()[0]])
        for w in words:
            for flag in w.split("|"):
                flag = flag.split("=")[0].rstrip(",.;:")
                if flag.startswith("-") and len(flag) > 1 and flag not in known:
                    return f"{command}: unknown option {flag}"
    return None


def inline_commands(text: str) -> list[str]:
    """The inline code spans of a Markdown text (outside fenced blocks) that are an `offboard`
    or `sitl` command."""
    prose = FENCE.sub("", text)
    spans = [s for s in re.findall(r"`([^`\n]+)`", prose) if re.match(r"^(offboard|sitl)( |$)", s)]
    return [s for s in spans if not _is_output(s.split())]


def _docs() -> dict[str, str]:
    return {str(p.relative_to(ROOT)): p.read_text() for p in DOC_FILES}


def test_checker_rejects_an_unknown_flag_and_subcommand() -> None:
    """The checkers themselves, on made-up commands: a flag or subcommand that does not exist, or an
    abbreviated flag, is an error; a real command line (with a comment and a chained command,
    beside a quoted output line) parses."""
    assert parse_error(["offboard", "sim", "--no-such-flag"]) is not None
    assert parse_error(["offboard", "no-such-command"]) is not None
    assert parse_error(["sitl", "bench", "--no-such-flag"]) is not None
    assert parse_error(["offboard", "campaign", "--gri", "h_s=0.5"]) is not None
    assert shell_commands(
        "pip install -e . && offboard sim helix --seed 3   # a comment\nsitl bench: x\n"
    ) == [["offboard", "sim", "helix", "--seed", "3"]]
    assert parse_error(["offboard", "sim", "helix", "--seed", "3"]) is None
    assert inline_error("offboard sim --no-such-flag") is not None
    assert inline_error("offboard no-such-command --seed 3") is not None
    assert inline_error("sitl replay RECORD.json [--profile px4-sih|paper]") is None


def test_every_command_in_a_code_block_parses() -> None:
    """Each `offboard ...` / `sitl ...` line of every shell code block in README.md and docs/**.md,
    run through the real parser (`parse_args`, nothing executed): no doc shows a subcommand, flag,
    choice or value type that the command line rejects."""
    found = 0
    errors = []
    for name, text in _docs().items():
        for block in code_blocks(text):
            for argv in shell_commands(block):
                found += 1
                if " ".join(argv[:2]) in NOT_YET:
                    continue
                if (err := parse_error(argv)) is not None:
                    errors.append(f"{name}: {shlex.join(argv)}: {err}")
    assert found >= 30, f"only {found} commands found: is the block parser broken?"
    assert errors == []


def test_every_command_named_in_prose_exists_with_its_flags() -> None:
    """Each inline `offboard ...` / `sitl ...` span of the README and the pages (tables, prose):
    its subcommand exists and every --flag it names is one of that command's options."""
    errors = []
    for name, text in _docs().items():
        for span in inline_commands(text):
            if (err := inline_error(span)) is not None:
                errors.append(f"{name}: `{span}`: {err}")
    assert errors == []


def test_not_yet_commands_are_still_missing() -> None:
    """NOT_YET exempts commands that are being written; once one exists its exemption must go
    (then the pages naming it are checked like every other)."""
    assert [c for c in NOT_YET if c in PARSERS] == []


def test_cli_reference_has_every_command_help() -> None:
    """The site's generated CLI reference (docs/hooks/cli_reference.py) has one section per parser,
    every `offboard` subcommand and the three `sitl` command lines among them, each with the
    parser's own usage line."""
    page = HOOK.render()
    main = PARSERS["offboard"]
    subs = next(a for a in main._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(subs) <= {c.split()[1] for c in PARSERS if c.startswith("offboard ")}
    assert {"sitl", "sitl bench", "sitl replay"} <= set(PARSERS)
    for command, parser in PARSERS.items():
        assert f"## `{command}`" in page
        assert parser.format_usage().split()[1] in page


def test_bundled_missions_listed_are_the_packages() -> None:
    """The missions page's "Bundled missions" table names exactly the files in
    offboard/mission/bundled/ (what `offboard sim NAME` accepts)."""
    text = (ROOT / "docs" / "guide" / "missions.md").read_text()
    section = text.split("## Bundled missions", 1)[1].split("\n## ", 1)[0]
    listed = re.findall(r"^\| `([a-z_0-9]+)` \|", section, re.M)
    assert sorted(listed) == sorted(bundled_mission_names())


def test_no_doc_command_writes_into_docs() -> None:
    """No command the README or the pages show names a path under docs/ (outputs go to the
    working directory or an --out the user names)."""
    bad = []
    for name, text in _docs().items():
        commands = [shlex.join(a) for b in code_blocks(text) for a in shell_commands(b)]
        commands += inline_commands(text)
        bad += [f"{name}: {c}" for c in commands if re.search(r"(^|[\s=])(\./)?docs/", c)]
    assert bad == []


def test_output_path_defaults_are_in_the_working_directory() -> None:
    """Every output option of every parser (--out, --suite-out, --report, --plot, --table,
    --log-dir, ...) defaults to nothing or to a relative path outside docs/, i.e. under the
    directory the command is run in."""
    outputs = re.compile(r"(^|_)(out|report|plot|table|log_dir|export)$")
    seen = []
    for command, parser in PARSERS.items():
        for action in parser._actions:
            if not outputs.search(action.dest or "") or action.default is None:
                continue
            seen.append(f"{command} {action.option_strings}")
            path = Path(str(action.default))
            assert not path.is_absolute(), (command, action.dest, path)
            assert path.parts[:1] != ("docs",), (command, action.dest, path)
    assert seen, "no output option with a default found: is the pattern broken?"


def test_readme_is_a_front_page_with_the_quickstart() -> None:
    """README.md is at most 300 lines and keeps the two Quickstart commands exactly."""
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 300
    for command in QUICKSTART:
        assert command in text
