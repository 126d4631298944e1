"""docs/presets.md documents every preset key that core.presets accepts."""

from pathlib import Path

from turntable_scanner.core.presets import SCHEMA

DOC = Path(__file__).resolve().parents[2] / "docs" / "presets.md"


def test_every_preset_key_is_documented_in_its_section():
    text = DOC.read_text()
    for section, keys in SCHEMA.items():
        part = text.split(f"### `{section}`", 1)[1].split("### `", 1)[0]
        missing = [k for k in keys if f"| `{k}` |" not in part]
        assert not missing, f"docs/presets.md, section {section}: no row for {missing}"
