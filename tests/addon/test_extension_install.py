"""The extension zip that `make extension` builds installs into Blender and scans.

1. tools/build_extension.py builds the linux-x64 zip of this Python's Blender generation (CPython
   3.13: Blender 5.1 and newer; 3.11: Blender 4.2-5.0, `make test-compat`) with Blender's own tool
   into tmp_path; downloads are cached in build/wheels, so only the first run on a machine goes to PyPI.
2. A fresh Python (so nothing this test process imported or registered interferes), with
   BLENDER_USER_RESOURCES pointing at a sandbox, installs the zip with
   `extensions.package_install_files` into the `user_default` repository, enabled on install, and
   saves the preferences.
3. Another fresh Python on the same sandbox starts Blender again (so the extension's wheels are on
   sys.path before the venv's site-packages, as after a restart of Blender), loads the preferences,
   and runs Create Rig, a two-pose 4-frame Cycles scan of an ico sphere through `scanner.scan` and
   Import Result (the error attribute and the heat-map material).

Both children write what they saw to a JSON file; the assertions are here.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXT_ID = "turntable_scanner"
MODULE = f"bl_ext.user_default.{EXT_ID}"
PLATFORM = "linux-x64"
MANIFEST_IN_ZIP = "blender_manifest.toml"

pytestmark = [
    pytest.mark.render,
    pytest.mark.skipif(not sys.platform.startswith("linux") or os.uname().machine != "x86_64",
                       reason="builds and installs the linux-x64 zip"),
]

# Imported by the scan and bundled as wheels: they must come from the extension's site-packages.
BUNDLED_IMPORTS = ["scipy", "open3d", "plotly", "tifffile"]
# Top-level distributions of wheels the zip must carry (installed into the sandbox).
BUNDLED_DIRS = ["scipy", "skimage", "tifffile", "imageio", "matplotlib", "plotly", "cv2", "pyvista", "open3d", "vtkmodules"]
# What Blender itself provides: allowed to come from outside the extension.
BLENDER_PROVIDES = {"bpy", "numpy", "requests", "certifi", "charset_normalizer", "idna", "urllib3",
                    "zstandard", "cython", "Cython"}

COMMON = textwrap.dedent("""
    import json, os, sys, time, traceback
    result = {"errors": []}
    out_json = sys.argv[1]
    sandbox = os.environ["BLENDER_USER_RESOURCES"]
    venv_sp = sys.argv[2]

    def save():
        with open(out_json, "w") as fh:
            json.dump(result, fh, indent=1, default=str)

    def modules_from(prefix):
        tops = {}
        for name, mod in list(sys.modules.items()):
            f = getattr(mod, "__file__", None)
            if f and os.path.abspath(f).startswith(prefix + os.sep):
                tops.setdefault(os.path.relpath(os.path.abspath(f), prefix).split(os.sep)[0], name)
        return tops
""")

INSTALL = COMMON + textwrap.dedent("""
    try:
        t0 = time.perf_counter()
        import bpy
        result["import_bpy_s"] = time.perf_counter() - t0
        result["extensions_dir"] = bpy.utils.user_resource("EXTENSIONS")
        result["repos"] = [r.module for r in bpy.context.preferences.extensions.repos]
        t0 = time.perf_counter()
        result["install"] = sorted(bpy.ops.extensions.package_install_files(
            filepath=sys.argv[3], repo="user_default", enable_on_install=True))
        result["install_s"] = time.perf_counter() - t0
        result["addons"] = [a.module for a in bpy.context.preferences.addons]
        mod = sys.modules.get(%(module)r)
        result["module_file"] = getattr(mod, "__file__", None)
        result["scene_has_settings"] = hasattr(bpy.types.Scene, "turntable_scanner")
        result["save_userpref"] = sorted(bpy.ops.wm.save_userpref())
    except Exception:
        result["errors"].append(traceback.format_exc())
    save()
""") % {"module": MODULE}

SCAN = COMMON + textwrap.dedent("""
    try:
        import bpy
        before = set(modules_from(venv_sp))
        result["sys_path"] = list(sys.path)
        bpy.ops.wm.read_userpref()  # the bpy module starts with factory preferences
        result["addons"] = [a.module for a in bpy.context.preferences.addons]
        mod = sys.modules.get(%(module)r)
        result["module_file"] = getattr(mod, "__file__", None)

        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=0.5)
        ob = bpy.context.active_object
        bpy.context.view_layer.objects.active = ob
        ob.select_set(True)
        s = bpy.context.scene.turntable_scanner
        s.preset = "quick"
        s.frames = 4
        s.resolution_percent = 10
        s.engine = "cycles"
        s.poses = "2"
        s.output_dir = sys.argv[3]
        result["create_rig"] = sorted(bpy.ops.scanner.create_rig())
        t0 = time.perf_counter()
        result["scan"] = sorted(bpy.ops.scanner.scan())
        result["scan_s"] = time.perf_counter() - t0
        result["forward_pct"] = s.forward_pct
        result["registration_rows"] = [r.scan for r in s.registration_poses]
        result["import"] = sorted(bpy.ops.scanner.import_result(directory=sys.argv[3]))
        recon = next(o for o in bpy.data.objects if o.get("scan_role") == "reconstruction")
        result["recon_attributes"] = sorted(a.name for a in recon.data.attributes)
        result["recon_materials"] = [m.name for m in recon.data.materials]
        result["imports"] = {n: getattr(sys.modules.get(n), "__file__", None) for n in %(bundled)r}
        result["new_from_venv"] = sorted(set(modules_from(venv_sp)) - before)
        result["repo_package_imported"] = "turntable_scanner" in sys.modules
    except Exception:
        result["errors"].append(traceback.format_exc())
    save()
""") % {"module": MODULE, "bundled": BUNDLED_IMPORTS}


def _run(script: str, name: str, args: list[str], env: dict, cwd: Path, timeout: float) -> tuple[dict, str, float]:
    path = cwd / f"{name}.py"
    path.write_text(script)
    out_json = cwd / f"{name}.json"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(path), str(out_json), *args], env=env, cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    log = f"--- {name} exit {proc.returncode}, {wall:.1f} s\n{proc.stdout[-6000:]}\n{proc.stderr[-6000:]}"
    assert out_json.exists(), f"{name} wrote no result\n{log}"
    result = json.loads(out_json.read_text())
    assert not result["errors"], "\n".join(result["errors"]) + "\n" + log
    return result, log, wall


def _venv_site_packages() -> Path:
    spec = importlib.util.find_spec("bpy")
    return Path(next(iter(spec.submodule_search_locations))).parent.resolve()


def test_zip_installs_enables_and_scans(tmp_path):
    timings = {}
    # 1. Build.
    dist = tmp_path / "dist"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"), "--platforms", PLATFORM,
                           "--blender", "this", "--out", str(dist), "--stage-dir", str(tmp_path / "stage")],
                          cwd=ROOT, capture_output=True, text=True, timeout=1800)
    timings["build"] = time.perf_counter() - t0
    assert proc.returncode == 0, f"build_extension.py failed:\n{proc.stdout[-8000:]}\n{proc.stderr[-8000:]}"
    sys.path.insert(0, str(ROOT / "tools"))
    import build_extension
    sys.path.pop(0)
    gen = build_extension.generation_of_python(sys.version_info)
    g = build_extension.GENERATIONS[gen]
    zips = sorted(dist.glob(f"{EXT_ID}-*-{PLATFORM.replace('-', '_')}.zip"))
    assert [z.name for z in zips] == [build_extension.zip_name(EXT_ID, "0.1.0", gen, PLATFORM)], \
        f"expected one {PLATFORM} zip for Blender {g['label']} in {dist}: {sorted(p.name for p in dist.iterdir())}"
    zip_path = zips[0]
    import tomllib
    import zipfile
    with zipfile.ZipFile(zip_path) as zf:
        manifest = tomllib.loads(zf.read(f"{MANIFEST_IN_ZIP}").decode())
        wheels = [n for n in zf.namelist() if n.endswith(".whl")]
    assert (manifest["blender_version_min"], manifest.get("blender_version_max")) == (g["min"], g["max"])
    cp = "cp" + g["python"].replace(".", "")
    compiled = [w for w in wheels if "-cp3" in w and "-abi3-" not in w]
    assert compiled and all(f"-{cp}-" in w for w in compiled), f"wheels not all for {cp}: {compiled}"
    shutil.rmtree(tmp_path / "stage")

    sandbox = tmp_path / "sandbox"
    sandbox.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(sandbox))
    env.pop("PYTHONPATH", None)
    venv_sp = str(_venv_site_packages())
    ext_dir = sandbox / "extensions"
    installed = ext_dir / "user_default" / EXT_ID
    wheels_sp = ext_dir / ".local" / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"

    # The extracted wheels (1.3 GB) and the zip (0.4 GB) go whatever the outcome: a failed run that kept
    # them filled a CI machine's disk and failed the tests after it.
    try:
        _install_and_scan(tmp_path, zip_path, env, venv_sp, ext_dir, installed, wheels_sp, timings)
    finally:
        shutil.rmtree(sandbox, ignore_errors=True)
        zip_path.unlink(missing_ok=True)


def _install_and_scan(tmp_path, zip_path, env, venv_sp, ext_dir, installed, wheels_sp, timings):
    # 2. Install and enable.
    res, log, timings["install_process"] = _run(INSTALL, "install", [venv_sp, str(zip_path)], env, tmp_path, 900)
    zip_mib = zip_path.stat().st_size / 2**20
    zip_path.unlink()
    timings["install"] = res["install_s"]
    assert Path(res["extensions_dir"]).resolve() == ext_dir.resolve(), \
        f"BLENDER_USER_RESOURCES was not used: extensions in {res['extensions_dir']}\n{log}"
    assert res["install"] == ["FINISHED"], log
    assert MODULE in res["addons"], f"{MODULE} not enabled; add-ons: {res['addons']}\n{log}"
    assert res["module_file"] and Path(res["module_file"]).resolve().is_relative_to(installed.resolve()), \
        f"{MODULE} was imported from {res['module_file']}, not from the installed copy {installed}"
    assert res["scene_has_settings"], "register() did not add Scene.turntable_scanner"
    assert (installed / "blender_manifest.toml").is_file()
    missing = [d for d in BUNDLED_DIRS if not (wheels_sp / d).is_dir()]
    assert not missing, f"wheels not installed into {wheels_sp}: {missing}"
    assert not (wheels_sp / "numpy").exists(), "the zip bundles numpy, which Blender ships"
    assert res["save_userpref"] == ["FINISHED"]

    # 3. A fresh start on the same sandbox: scan through the operator.
    out = tmp_path / "scan_out"
    res, log, timings["scan_process"] = _run(SCAN, "scan", [venv_sp, str(out)], env, tmp_path, 900)
    timings["scan"] = res["scan_s"]
    assert MODULE in res["addons"], f"{MODULE} not enabled after restart; add-ons: {res['addons']}\n{log}"
    assert res["module_file"] and Path(res["module_file"]).resolve().is_relative_to(installed.resolve()), \
        f"after restart {MODULE} was imported from {res['module_file']}, not from {installed}"
    assert res["create_rig"] == ["FINISHED"] and res["scan"] == ["FINISHED"], log
    for pose in ("scan_00", "scan_01"):
        assert (out / pose / "scan.json").is_file()
        frames = sorted((out / pose / "frames").glob("*.tif"))
        assert len(frames) == 4, f"{pose}: expected 4 frames, found {[f.name for f in frames]}"
    assert (out / "mesh.ply").is_file() and (out / "mesh.ply").stat().st_size > 0
    report = json.loads((out / "report.json").read_text())
    assert [p["frames_rendered"] for p in report.get("capture", {}).get("poses", [])] == [4, 4], report.get("capture")
    assert res["registration_rows"] == ["scan_00", "scan_01"]
    assert res["import"] == ["FINISHED"] and "scan_error" in res["recon_attributes"]
    assert res["recon_materials"] == ["Scanner Error Heat Map"], res["recon_materials"]
    # The scan ran on the extension's own wheels, not on the venv's copies of them.
    for name, f in res["imports"].items():
        assert f and Path(f).resolve().is_relative_to(wheels_sp.resolve()), \
            f"{name} was imported from {f}, not from the extension's wheels in {wheels_sp}"
    stray = [m for m in res["new_from_venv"] if m.split(".")[0] not in BLENDER_PROVIDES]
    assert not stray, (f"the scan imported {stray} from {venv_sp}: the zip lacks these wheels "
                       f"(Blender provides only {sorted(BLENDER_PROVIDES)})")
    assert not res["repo_package_imported"], "the repository's turntable_scanner package got imported"

    print(f"\nzip {zip_path.name}: {zip_mib:.1f} MiB; " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()))
