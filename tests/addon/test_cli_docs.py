"""docs/cli.md is generated from the command line's parser (tools/make_cli_docs.py): it fails here
when a flag, default or help text changed and the page was not made again."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("make_cli_docs", ROOT / "tools" / "make_cli_docs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_docs_cli_md_is_the_parsers_own_reference():
    tool = _tool()
    text = tool.render()
    assert (ROOT / "docs" / "cli.md").read_text() == text, \
        "docs/cli.md is stale: run .venv/bin/python tools/make_cli_docs.py"
    from turntable_scanner.addon.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    for name, p in sub.choices.items():  # every command and every flag is on the page
        assert f"## `{name}`" in text
        for action in p._actions[1:]:  # [0] is -h, --help
            for option in action.option_strings:
                assert f"`{option}" in text, (name, option)
