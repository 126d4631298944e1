"""turntable_scanner.core is bpy-free: every module imports where Blender cannot be imported.

The import check runs in a fresh Python (this test process may already have bpy loaded by other
tests), with a meta-path finder in front that refuses bpy and Blender's other modules and records
who asked. A source check backs it up: no file in core/ says `import bpy` or `from bpy`, and no
import statement in it (top-level or inside a function) names a Blender-only module.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import textwrap
from pathlib import Path

CORE = Path(__file__).resolve().parents[2] / "core"

# Modules that exist only inside Blender (or the bpy wheel).
BLENDER_ONLY = {"bpy", "_bpy", "bpy_extras", "bpy_types", "bmesh", "mathutils", "gpu", "gpu_extras", "bgl",
                "blf", "aud", "idprop", "imbuf", "freestyle", "bl_math", "bl_ui", "bl_operators",
                "addon_utils", "_bpy_internal"}

CHILD = textwrap.dedent("""
    import importlib, importlib.abc, json, pkgutil, sys, traceback

    BLOCKED = set(json.loads(sys.argv[1]))
    attempts = []

    class NoBlender(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                frames = [f"{f.filename}:{f.lineno}" for f in traceback.extract_stack()[:-1]
                          if "importlib" not in f.filename]
                attempts.append({"module": name, "from": frames[-3:]})
                raise ImportError(f"{name} is blocked: turntable_scanner.core must not need Blender")
            return None

    sys.meta_path.insert(0, NoBlender())
    for name in list(sys.modules):
        if name.split(".")[0] in BLOCKED:
            del sys.modules[name]

    result = {"imported": [], "failed": {}}
    import turntable_scanner.core as core
    result["core_file"] = core.__file__
    result["imported"].append(core.__name__)

    def onerror(name):
        result["failed"][name] = traceback.format_exc()

    for info in pkgutil.walk_packages(core.__path__, prefix=core.__name__ + ".", onerror=onerror):
        try:
            importlib.import_module(info.name)
            result["imported"].append(info.name)
        except BaseException:
            result["failed"][info.name] = traceback.format_exc()

    result["attempts"] = attempts
    result["blender_modules_loaded"] = sorted(n for n in sys.modules if n.split(".")[0] in BLOCKED)
    print(json.dumps(result))
""")


def _core_modules() -> list[str]:
    names = []
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        names.append(".".join(["turntable_scanner", "core", *parts]))
    return names


def test_every_core_module_imports_without_bpy(tmp_path):
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(sorted(BLENDER_ONLY))],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, f"child failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])

    assert Path(result["core_file"]).resolve().parent == CORE.resolve(), \
        f"imported turntable_scanner.core from {result['core_file']}, not this checkout's {CORE}"
    assert not result["failed"], "core modules that fail to import without Blender:\n" + "\n".join(
        f"--- {name}\n{tb}" for name, tb in result["failed"].items())
    assert not result["attempts"], f"core tried to import Blender modules: {result['attempts']}"
    assert not result["blender_modules_loaded"], result["blender_modules_loaded"]
    missing = sorted(set(_core_modules()) - set(result["imported"]))
    assert not missing, f"pkgutil did not reach {missing}"
    assert len(result["imported"]) > 5


def test_core_sources_do_not_import_bpy():
    files = sorted(p for p in CORE.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    assert any(p.suffix == ".py" for p in files)
    text_hits, ast_hits = [], []
    for path in files:
        text = path.read_text(errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            if "import bpy" in line or "from bpy" in line:
                text_hits.append(f"{path.relative_to(CORE.parent)}:{lineno}: {line.strip()}")
        if path.suffix != ".py":
            continue
        for node in ast.walk(ast.parse(text, filename=str(path))):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
                  in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant)
                  and isinstance(node.args[0].value, str)):
                mods = [node.args[0].value]
            else:
                continue
            for mod in mods:
                if mod.split(".")[0] in BLENDER_ONLY:
                    ast_hits.append(f"{path.relative_to(CORE.parent)}:{node.lineno}: imports {mod}")
    assert not text_hits, "core/ must stay free of bpy:\n" + "\n".join(text_hits)
    assert not ast_hits, "core/ must stay free of Blender modules:\n" + "\n".join(ast_hits)
