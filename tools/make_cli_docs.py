"""docs/cli.md from the command line's own parser (addon/cli.py build_parser), so the reference
cannot drift from the code: every command, every flag, its default, choices and help text.

    .venv/bin/python tools/make_cli_docs.py            # rewrite docs/cli.md
    .venv/bin/python tools/make_cli_docs.py --check    # exit 1 when docs/cli.md is stale

tests/addon/test_cli_docs.py fails when docs/cli.md is not what this script writes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "cli.md"
WIDTH = 100  # usage lines wrapped at this width, whatever the terminal

INTRO = """# Command line reference

*Generated from the argument parser in `addon/cli.py` by `tools/make_cli_docs.py`; do not edit by
hand (a test fails when this page and the parser disagree). The guide to what the commands are for
is the [README](../README.md#command-line); file formats are in [formats.md](formats.md).*

One parser, reachable two ways:

- `.venv/bin/turntable-scanner COMMAND ...` in the project's virtual environment (Blender as a
  Python module, `bpy` from PyPI), and `python -m turntable_scanner.addon.cli COMMAND ...`;
- `blender --background --command turntable_scanner COMMAND ...` in a Blender with the extension
  enabled.

Exit codes: `0` success; `1` internal error (one line; `--debug` prints the traceback); `2` usage or
input error (the message names the file and the field or frame); `3` finished, but flagged (the mesh
fails the 2020 report's rule against the ground truth, frames were saturated or had no laser, the
object overflowed the turntable, a pose's registration failed, or an object of a batch failed or was
flagged); `130` interrupted (frames rendered so far are kept: rerun with `--resume`).
"""


def _load_parser():
    if str(ROOT.parent) not in sys.path:
        sys.path.insert(0, str(ROOT.parent))
    from turntable_scanner.addon.cli import build_parser  # the repository root is the package
    return build_parser()


def _formatter(prog):
    return argparse.HelpFormatter(prog, width=WIDTH, max_help_position=30)


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _flag(action: argparse.Action) -> str:
    if not action.option_strings:
        name = action.metavar or action.dest.upper()
        return f"`{name}`" + (" ..." if action.nargs in ("+", "*") else "")
    metavar = ""
    if action.nargs != 0:
        if action.choices is not None and action.metavar is None:
            metavar = " {" + ",".join(str(c) for c in action.choices) + "}"
        else:
            m = action.metavar or action.dest.upper()
            metavar = " " + (" ".join(m) if isinstance(m, tuple) else m)
            if action.nargs in ("+", "*"):
                metavar += " ..."
            elif isinstance(action.nargs, int) and action.nargs > 1:
                metavar = " " + " ".join([m] * action.nargs) if isinstance(m, str) else metavar
    return ", ".join(f"`{o}{metavar}`" for o in action.option_strings)


def _default(action: argparse.Action) -> str:
    if not action.option_strings or action.nargs == 0 or action.default in (None, argparse.SUPPRESS):
        return ""
    d = action.default
    if isinstance(d, (list, tuple)):
        d = " ".join(str(x) for x in d)
    return f"`{d}`"


def _section(name: str, parser: argparse.ArgumentParser, summary: str) -> list[str]:
    parser.formatter_class = _formatter
    usage = parser.format_usage().strip()
    if usage.startswith("usage: "):
        usage = usage[len("usage: "):]
    summary = " ".join(summary.split())
    out = [f"## `{name}`", "", summary[:1].upper() + summary[1:] + ".", "", "```", usage, "```", ""]
    if parser.description:
        out += [parser.description.strip(), ""]
    rows = [a for a in parser._actions if not isinstance(a, argparse._HelpAction)]
    if rows:
        out += ["| argument | default | what it does |", "|---|---|---|"]
        for a in rows:
            help_text = (a.help or "") % {"default": a.default} if a.help and "%(" in a.help else (a.help or "")
            choices = ""
            if a.choices is not None and a.option_strings and a.metavar is not None:
                choices = " (one of " + ", ".join(f"`{c}`" for c in a.choices) + ")"
            out.append(f"| {_flag(a)} | {_default(a)} | {_cell(help_text)}{choices} |")
        out.append("")
    return out


def render() -> str:
    parser = _load_parser()
    parser.formatter_class = _formatter
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help or "" for c in sub._choices_actions}
    lines = [INTRO, "## Options of every command", "", "```", parser.format_usage().strip()[len("usage: "):], "```", "",
             "| argument | what it does |", "|---|---|"]
    for a in parser._actions:
        if a.option_strings and not isinstance(a, argparse._HelpAction):
            lines.append(f"| {_flag(a)} | {_cell(a.help)} |")
    lines += ["", "Commands: " + ", ".join(f"[`{n}`](#{n})" for n in sub.choices), ""]
    for name, p in sub.choices.items():
        lines += _section(name, p, helps.get(name, ""))
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/cli.md differs from the parser")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        if not DOC.exists() or DOC.read_text() != text:
            print(f"{DOC} is stale: run .venv/bin/python tools/make_cli_docs.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text)
    print(f"Written {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
