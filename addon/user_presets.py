"""The presets menu: the presets shipped in presets/ and the user's own, saved in Blender's user
config folder (`turntable_scanner/presets/NAME.json`). Both are validated by core.presets on load."""

from __future__ import annotations

import json
import re
from pathlib import Path

import bpy

from ..core.errors import InputError
from ..core.presets import PRESET_DIR, available, load_preset, validate_preset

USER_PREFIX = "user:"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9 _.-]{0,62}$")


def user_preset_dir(create: bool = False) -> Path:
    """Where the user's presets live (Blender's user config folder)."""
    return Path(bpy.utils.user_resource("CONFIG", path="turntable_scanner/presets", create=create))


def user_presets() -> list[str]:
    d = user_preset_dir()
    return sorted(p.stem for p in d.glob("*.json")) if d.is_dir() else []


def preset_choices() -> list[tuple[str, str, str]]:
    """(identifier, label, description) of every preset: shipped ones by name, the user's as user:NAME."""
    items = [(n, n, f"presets/{n}.json") for n in available()]
    items += [(USER_PREFIX + n, f"{n} (saved)", str(user_preset_dir() / f"{n}.json")) for n in user_presets()]
    return items


def preset_path(identifier: str) -> Path:
    """The JSON file of a preset identifier (a shipped name, or user:NAME)."""
    if identifier.startswith(USER_PREFIX):
        return user_preset_dir() / f"{identifier[len(USER_PREFIX):]}.json"
    return PRESET_DIR / f"{identifier}.json"


def save_user_preset(name: str, preset: dict, description: str = "") -> Path:
    """Validate and write a preset (its three sections) as the user's NAME.json; returns the path."""
    if not _NAME.match(name or ""):
        raise InputError(f"preset name {name!r} is not usable as a file name; expected letters, digits, "
                         "space, '_', '-' or '.', starting with a letter or digit")
    data = {"name": name, "description": description or f"Saved from Blender ({preset.get('name')} edited)",
            **{s: preset[s] for s in ("capture", "rig", "reconstruct")}}
    folder = user_preset_dir(create=True)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    validate_preset(data, path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)
    load_preset(path)  # what the menu will load must load
    return path
