#!/usr/bin/env python3
"""Build installable Blender extension zips of Turntable Scanner, one per Blender generation and platform.

    python tools/build_extension.py --platforms linux-x64 windows-x64 --blender 4.2 5.1 --out dist

A Blender generation is the Blender versions that embed one CPython: 4.2 LTS to 5.0 embed 3.11,
5.1 and newer (5.2 LTS) embed 3.13. Compiled wheels are built for one CPython, so each generation
gets its own zip (`turntable_scanner-VERSION-blender4.2-5.0-PLATFORM.zip`,
`turntable_scanner-VERSION-blender5.1plus-PLATFORM.zip`) with its own `blender_version_min`/`max`.
For each generation and platform this downloads (with pip, binary wheels only, for that CPython,
pinned by that generation's requirements file) the packages the extension needs inside Blender, leaves out the ones Blender already bundles (numpy, requests, ...),
stages a copy of the extension source with its wheels in build/extension/<platform>/, writes the
`platforms` and `wheels` lists into the staged manifest and builds with Blender's own extension
tool (blender_ext.py, which ships inside the bpy wheel): `validate` on the source manifest before
any download, then `validate` and `build --split-platforms` on the staged copy, then `validate` on
the zip.

Downloads are cached in --wheel-cache (default build/wheels/<platform>-cp<python>/); a later run with the same
requirements, constraints and pip tags reuses the cached resolution without touching the network.

Plain Python: it does not import bpy (it only locates the bpy package on disk).
"""

from __future__ import annotations

import argparse
import email.parser
import glob
import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
STAGE = ROOT / "build" / "extension"
MANIFEST = "blender_manifest.toml"

# What the staged copy holds: the extension package, nothing else from the repository.
SOURCE_ITEMS = ["__init__.py", MANIFEST, "addon", "core", "operators", "presets", "README.md", "LICENSE"]
SOURCE_REQUIRED = ["__init__.py", MANIFEST, "addon", "core", "operators", "presets"]

# What the extension imports inside Blender (see core/ and addon/). numpy comes with Blender.
RUNTIME_REQUIREMENTS = ["scipy", "scikit-image", "tifffile", "imageio", "matplotlib", "pyvista", "opencv-python-headless",
                        "plotly"]  # plotly: report.html's 3-D view (Open3D brings it too)


# Blender generation -> the CPython it embeds, the Blender versions of its zip (max is exclusive) and
# the pins used as constraints for its wheels.
GENERATIONS: dict[str, dict] = {
    "4.2": {"label": "4.2-5.0", "python": "3.11", "python_full": "3.11.9", "min": "4.2.0", "max": "5.1.0",
            "requirements": "requirements-compat.txt"},
    "5.1": {"label": "5.1plus", "python": "3.13", "python_full": "3.13.9", "min": "5.1.0", "max": None,
            "requirements": "requirements.txt"},
}


def generation_of_python(version: tuple[int, int]) -> str:
    """The generation whose Blender embeds this CPython (e.g. the bpy module of this venv)."""
    for gen, g in GENERATIONS.items():
        if tuple(int(x) for x in g["python"].split(".")) == tuple(version[:2]):
            return gen
    raise BuildError(f"no Blender generation embeds Python {version[0]}.{version[1]}; known: "
                     + ", ".join(f"{g['label']} (Python {g['python']})" for g in GENERATIONS.values()))


def zip_name(ext_id: str, version: str, gen: str, plat: str) -> str:
    return f"{ext_id}-{version}-blender{GENERATIONS[gen]['label']}-{plat.replace('-', '_')}.zip"

# Blender's bundled Python packages (Blender 4.2 - 5.0): a wheel of any of these in an extension is
# at best dead weight and at worst shadows Blender's own copy (extension wheels come first on
# sys.path). The PyPI bpy module declares the same set as its dependencies (cython, numpy,
# requests, zstandard) and requests brings the rest; bundled_with_blender() adds what it finds
# there, so the list follows bpy when it changes.
BLENDER_BUNDLED = {"numpy", "requests", "certifi", "charset-normalizer", "idna", "urllib3", "zstandard", "cython"}


def _manylinux(arch: str) -> list[str]:
    # pip --platform matches tags exactly (it only expands manylinux2014/2010 and macOS versions),
    # so list every glibc from newest to oldest. open3d-cpu 0.20 is manylinux_2_35; Blender's
    # own Linux builds need glibc 2.28, so such a wheel narrows what the zip runs on (reported).
    return [f"manylinux_2_{minor}_{arch}" for minor in range(35, 16, -1)] + [
        f"manylinux2014_{arch}", f"linux_{arch}"]


# Blender platform -> pip tags, the PEP 508 marker environment, and the open3d distribution.
# macOS: pip expands `macosx_X_Y_arch` to every older macOS and to universal2. scipy 1.17 has no
# arm64 wheel for macOS 11, so arm64 targets macOS 12 (Blender 4.2-5.0 need macOS 11.2).
PLATFORMS: dict[str, dict] = {
    "linux-x64": {
        "pip_platforms": _manylinux("x86_64"),
        "env": {"sys_platform": "linux", "platform_system": "Linux", "platform_machine": "x86_64",
                "os_name": "posix"},
        "open3d": "open3d-cpu",
    },
    "windows-x64": {
        "pip_platforms": ["win_amd64"],
        "env": {"sys_platform": "win32", "platform_system": "Windows", "platform_machine": "AMD64",
                "os_name": "nt"},
        "open3d": "open3d",
    },
    "macos-arm64": {
        "pip_platforms": ["macosx_12_0_arm64"],
        "env": {"sys_platform": "darwin", "platform_system": "Darwin", "platform_machine": "arm64",
                "os_name": "posix"},
        "open3d": "open3d",
    },
    "macos-x64": {
        "pip_platforms": ["macosx_11_0_x86_64"],
        "env": {"sys_platform": "darwin", "platform_system": "Darwin", "platform_machine": "x86_64",
                "os_name": "posix"},
        "open3d": "open3d",
    },
}


class BuildError(Exception):
    """A failure with a message that says what to do; printed without a traceback."""


def log(msg: str) -> None:
    print(f"build_extension: {msg}", flush=True)


# ----------------------------------------------------------------------------------------------
# Packaging helpers (PEP 503 names, PEP 508 markers, wheel metadata)

try:
    from packaging.requirements import Requirement
except ImportError:  # pip vendors it
    from pip._vendor.packaging.requirements import Requirement


def canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def marker_env(plat: str, gen: str, extra: str = "") -> dict[str, str]:
    g = GENERATIONS[gen]
    env = {
        "implementation_name": "cpython",
        "implementation_version": g["python_full"],
        "platform_python_implementation": "CPython",
        "python_version": g["python"],
        "python_full_version": g["python_full"],
        "platform_release": "",
        "platform_version": "",
        "extra": extra,
    }
    env.update(PLATFORMS[plat]["env"])
    return env


def marker_true(req: "Requirement", plat: str, gen: str, extra: str = "") -> bool:
    return req.marker is None or req.marker.evaluate(marker_env(plat, gen, extra))


def wheel_name_version(filename: str) -> tuple[str, str]:
    parts = filename[:-4].split("-")
    if len(parts) not in (5, 6):
        raise BuildError(f"not a wheel file name: {filename}")
    return canon(parts[0]), parts[1]


def wheel_requires(path: Path) -> list[str]:
    """Requires-Dist lines of a wheel's METADATA."""
    with zipfile.ZipFile(path) as zf:
        names = [n for n in zf.namelist() if n.count("/") == 1 and n.endswith(".dist-info/METADATA")]
        if not names:
            raise BuildError(f"{path.name}: no .dist-info/METADATA inside; delete it from {path.parent}")
        meta = email.parser.BytesParser().parsebytes(zf.read(names[0]), headersonly=True)
    return meta.get_all("Requires-Dist") or []


def bundled_with_blender() -> set[str]:
    """BLENDER_BUNDLED plus bpy's declared dependencies and theirs, as installed here."""
    names = set(BLENDER_BUNDLED)
    try:
        from importlib import metadata
        todo = [canon(Requirement(r).name) for r in (metadata.requires("bpy") or [])
                if Requirement(r).marker is None]
        while todo:
            n = todo.pop()
            if n in names and n not in BLENDER_BUNDLED:
                continue
            names.add(n)
            try:
                reqs = metadata.requires(n) or []
            except metadata.PackageNotFoundError:
                continue
            for r in reqs:
                req = Requirement(r)
                if req.marker is None and canon(req.name) not in names:
                    todo.append(canon(req.name))
    except Exception:  # no bpy here: the fixed list
        pass
    return names


# ----------------------------------------------------------------------------------------------
# Blender's extension tool, found inside the bpy wheel without importing bpy

def _bpy_version_dirs() -> list[Path]:
    spec = importlib.util.find_spec("bpy")
    roots = list(spec.submodule_search_locations or []) if spec else []
    if not roots:
        for sp in sys.path:
            if (Path(sp) / "bpy").is_dir():
                roots.append(str(Path(sp) / "bpy"))
    dirs = [Path(d) for r in roots for d in glob.glob(os.path.join(r, "[0-9]*.[0-9]*"))]

    def key(p: Path):
        return tuple(int(x) for x in re.findall(r"\d+", p.name))
    return sorted((d for d in dirs if d.is_dir()), key=key, reverse=True)


def find_blender_tool(explicit: str | None) -> tuple[Path, Path | None]:
    """(blender_ext.py, tags.py or None)."""
    if explicit:
        tool = Path(explicit)
        if not tool.is_file():
            raise BuildError(f"--blender-ext {tool}: no such file")
        tags = tool.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py" \
            if len(tool.parents) > 3 else None
        return tool, tags if tags and tags.is_file() else None
    for vdir in _bpy_version_dirs():
        tool = vdir / "scripts" / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"
        if tool.is_file():
            tags = vdir / "scripts" / "modules" / "_bpy_internal" / "extensions" / "tags.py"
            return tool, tags if tags.is_file() else None
    raise BuildError("Blender's extension tool (bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py) "
                     f"was not found; run this with the Python that has bpy installed (make setup, then "
                     f".venv/bin/python), or pass --blender-ext PATH. This Python: {sys.executable}")


def run_blender_tool(tool: Path, args: list[str], what: str) -> str:
    cmd = [sys.executable, str(tool), *args]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    out = (proc.stdout + proc.stderr).strip()
    if proc.returncode != 0:
        raise BuildError(f"{what} failed (blender_ext.py exit {proc.returncode}):\n{out}\n"
                         f"command: {' '.join(cmd)}")
    return out


# ----------------------------------------------------------------------------------------------
# Wheels

def constraints_for(plat: str, gen: str, requirements_file: Path, dest: Path) -> Path:
    """requirements.txt with the lines whose markers hold on `plat`, markers removed.

    pip evaluates markers against the machine it runs on, not the --platform target, so a
    constraint like `open3d==0.19.0; sys_platform != "linux"` must be resolved here."""
    lines = [f"# {requirements_file.name} filtered for {plat} by tools/build_extension.py"]
    for raw in requirements_file.read_text().splitlines():
        line = raw.split(" #", 1)[0].strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("-"):
            raise BuildError(f"{requirements_file}: option lines ({line!r}) are not supported in constraints")
        try:
            req = Requirement(line)
        except Exception as exc:
            raise BuildError(f"{requirements_file}: cannot parse {line!r}: {exc}") from None
        if canon(req.name) == "bpy" or not marker_true(req, plat, gen):
            continue
        req.marker = None
        lines.append(str(req))
    path = dest / "constraints.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def pip_download(plat: str, gen: str, reqs: list[str], constraints: Path, dest: Path) -> set[str]:
    """Run pip download; return the file names pip used (saved now or already in dest)."""
    py = GENERATIONS[gen]["python"]
    cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--progress-bar", "off",
           "--disable-pip-version-check", "--python-version", py, "--implementation", "cp",
           "--abi", f"cp{py.replace('.', '')}"]
    for tag in PLATFORMS[plat]["pip_platforms"]:
        cmd += ["--platform", tag]
    cmd += ["-c", str(constraints), "--dest", str(dest), *reqs]
    log(f"{plat}: pip download {' '.join(reqs)}")
    proc = subprocess.Popen(cmd, cwd=dest, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line.rstrip())
        if line.lstrip().startswith(("Downloading", "Saved")):
            print(f"  [{plat}] {line.strip()}", flush=True)
    rc = proc.wait()
    if rc != 0:
        first = next((i for i, ln in enumerate(lines) if ln.startswith("ERROR")), max(0, len(lines) - 25))
        detail = [ln for ln in lines[first:first + 40] if ln.strip()]
        # Which packages: "no matching distributions" block, or "requirement X" / "found for X".
        culprits: list[str] = []
        for i, ln in enumerate(lines):
            m = re.search(r"(?:satisfies the requirement|No matching distribution found for) (\S+)", ln)
            if m:
                culprits.append(m.group(1))
            if "no matching distributions available" in ln:
                for nxt in lines[i + 1:]:
                    if not nxt.startswith("    "):
                        break
                    culprits.append(nxt.strip())
        culprits = sorted(set(culprits))
        raise BuildError(
            f"pip download failed for platform {plat} (pip tags {' '.join(PLATFORMS[plat]['pip_platforms'])}, "
            f"CPython {py}, binary wheels only)"
            + (f"; no wheel for: {', '.join(culprits)}" if culprits else "") + ":\n  "
            + "\n  ".join(detail)
            + f"\nconstraints used: {constraints} (requirements.txt filtered for {plat})")
    used = set()
    for ln in lines:
        m = re.match(r"\s*(?:Saved|File was already downloaded)\s+(.+\.whl)\s*$", ln)
        if m:
            used.add(os.path.basename(m.group(1)))
    return used


def closure(plat: str, gen: str, top: list[str], wheels: dict[str, Path], skip: set[str]) -> tuple[set[str], set[str]]:
    """Projects needed on `plat` from `top`, evaluating markers for `plat` (not for this machine).

    Returns (needed project names present in `wheels`, needed names missing from `wheels`)."""
    needed, missing = set(), set()
    seen: set[tuple[str, str]] = set()
    todo = [(Requirement(r), "") for r in top]
    while todo:
        req, from_extra = todo.pop()
        if not marker_true(req, plat, gen, from_extra):
            continue
        name = canon(req.name)
        if name in skip:
            continue
        if name not in wheels:
            bare = Requirement(str(req))
            bare.marker = None
            missing.add(str(bare))
            continue
        needed.add(name)
        for extra in [""] + sorted(req.extras):
            if (name, extra) in seen:
                continue
            seen.add((name, extra))
            for line in wheel_requires(wheels[name]):
                dep = Requirement(line)
                # Plain dependencies when extra == ""; those of `extra` otherwise.
                if dep.marker is not None and "extra" in str(dep.marker):
                    if extra and dep.marker.evaluate(marker_env(plat, gen, extra)):
                        todo.append((dep, extra))
                    continue
                if not extra:
                    todo.append((dep, ""))
    return needed, missing


def wheels_for_platform(plat: str, gen: str, cache_root: Path, requirements_file: Path, skip: set[str]) -> list[Path]:
    py = GENERATIONS[gen]["python"]
    dest = (cache_root / f"{plat}-cp{py.replace('.', '')}").resolve()
    dest.mkdir(parents=True, exist_ok=True)
    constraints = constraints_for(plat, gen, requirements_file, dest)
    top = [*RUNTIME_REQUIREMENTS, PLATFORMS[plat]["open3d"]]
    key = hashlib.sha256(json.dumps({
        "top": top, "constraints": constraints.read_text(), "tags": PLATFORMS[plat]["pip_platforms"],
        "python": py, "skip": sorted(skip), "version": 2}).encode()).hexdigest()
    stamp = dest / "resolved.json"
    if stamp.exists():
        try:
            cached = json.loads(stamp.read_text())
            files = [dest / f for f in cached["files"]]
            if cached.get("key") == key and all(f.is_file() for f in files):
                log(f"{plat}: {len(files)} wheels from the cache {dest} (delete resolved.json to resolve again)")
                return files
        except (ValueError, KeyError, TypeError):
            pass

    extra: list[str] = []
    for _ in range(6):
        used = pip_download(plat, gen, top + extra, constraints, dest)
        wheels: dict[str, Path] = {}
        for fname in sorted(used):
            name, _version = wheel_name_version(fname)
            if name in wheels:
                raise BuildError(f"{plat}: pip used two wheels of {name}: {wheels[name].name} and {fname}")
            wheels[name] = dest / fname
        needed, missing = closure(plat, gen, top, wheels, skip)
        # pip judged markers for this machine: add what the target needs and pip left out.
        new = sorted(set(missing) - set(extra))
        if not new:
            break
        log(f"{plat}: dependencies whose markers hold on {plat} but not here: {', '.join(new)}")
        extra += new
    else:
        raise BuildError(f"{plat}: dependencies still missing after several pip runs: {', '.join(sorted(missing))}")
    if missing:
        raise BuildError(f"{plat}: pip did not download {', '.join(sorted(missing))}")

    dropped = sorted(w.name for n, w in wheels.items() if n in skip)
    unused = sorted(w.name for n, w in wheels.items() if n not in skip and n not in needed)
    if dropped:
        log(f"{plat}: left out, Blender bundles them: {', '.join(dropped)}")
    if unused:
        log(f"{plat}: left out, not needed on {plat} (pip judged markers for this machine): {', '.join(unused)}")
    files = sorted(wheels[n] for n in needed)
    stamp.write_text(json.dumps({"key": key, "files": [f.name for f in files]}, indent=1))
    return files


# ----------------------------------------------------------------------------------------------
# Staging and building

def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string for these ASCII paths


def check_source() -> None:
    src_manifest = ROOT / MANIFEST
    data = tomllib.loads(src_manifest.read_text())
    for key in ("wheels", "platforms"):
        if key in data:
            raise BuildError(f"{src_manifest}: remove `{key}`; tools/build_extension.py writes it into the "
                             "staged copy from the wheels it downloads")
    for item in SOURCE_REQUIRED:
        if not (ROOT / item).exists():
            raise BuildError(f"{ROOT / item} is missing; the extension needs it")


def stage(plat: str, gen: str, wheels: list[Path], blender_ext_mod, stage_root: Path = STAGE) -> Path:
    """<stage_root>/<plat>-blender<generation>/: the extension source, wheels/ and a manifest naming
    both, with the generation's Blender versions.

    One staged copy per generation and platform: the platforms do not need the same pure-Python wheels
    (open3d 0.19 needs addict, pandas, ... that open3d-cpu 0.20 does not), and a wheel tagged
    `any` goes into every zip that `build --split-platforms` makes from one source."""
    dest = stage_root / f"{plat}-blender{GENERATIONS[gen]['label']}"
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".*")
    for item in SOURCE_ITEMS:
        src = ROOT / item
        if src.is_dir():
            shutil.copytree(src, dest / item, ignore=ignore)
        elif src.is_file():
            shutil.copy2(src, dest / item)

    # Blender's tool picks each zip's wheels by platform tag: check it picks exactly these.
    names = [w.name for w in wheels]
    dropped = [n for n in names
               if not blender_ext_mod.blender_platform_compatible_with_wheel_platform_from_filepath(plat, n)]
    if dropped:
        raise BuildError(f"{plat}: Blender's build tool would leave out {', '.join(dropped)} (its platform tag "
                         f"does not map to {plat})")
    wheel_dir = dest / "wheels"
    wheel_dir.mkdir()
    for w in wheels:
        try:
            os.link(w, wheel_dir / w.name)
        except OSError:
            shutil.copy2(w, wheel_dir / w.name)

    # `platforms` and `wheels` are top-level keys: they go before the first [table].
    text = (dest / MANIFEST).read_text()
    generated = (
        "\n# Added by tools/build_extension.py (staged copy only).\n"
        f"platforms = [{_toml_str(plat)}]\n"
        "wheels = [\n" + "".join(f"  {_toml_str('./wheels/' + n)},\n" for n in sorted(names)) + "]\n\n")
    g = GENERATIONS[gen]
    text = re.sub(r"^blender_version_(min|max)\s*=.*\n", "", text, flags=re.M)
    generated += f"blender_version_min = {_toml_str(g['min'])}\n"
    if g["max"]:
        generated += (f"# Exclusive: the wheels are for CPython {g['python']}; Blender {g['max'][:3]} embeds another.\n"
                      f"blender_version_max = {_toml_str(g['max'])}\n")
    m = re.search(r"^\s*\[", text, flags=re.M)
    text = text[:m.start()] + generated + "\n" + text[m.start():] if m else text + "\n" + generated
    (dest / MANIFEST).write_text(text)
    staged = tomllib.loads(text)
    if (staged.get("platforms") != [plat] or len(staged.get("wheels", ())) != len(names)
            or staged.get("blender_version_min") != g["min"] or staged.get("blender_version_max") != g["max"]):
        raise BuildError(f"{dest / MANIFEST}: could not add platforms/wheels/Blender versions as top-level keys")
    return dest


def min_os(plat: str, wheels: list[Path]) -> str:
    """The newest OS any of the wheels asks for (glibc on Linux, macOS version on macOS)."""
    best, who = (0, 0), ""
    for w in wheels:
        tags = w.name[:-4].split("-")[-1].split(".")
        if plat.startswith("linux"):
            vers = [(int(a), int(b)) for t in tags for a, b in re.findall(r"manylinux_(\d+)_(\d+)_", t)]
            vers += [(2, 17) for t in tags if t.startswith("manylinux2014")]
            vers += [(2, 12) for t in tags if t.startswith("manylinux2010")]
            vers += [(2, 5) for t in tags if t.startswith("manylinux1")]
        elif plat.startswith("macos"):
            vers = [(int(a), int(b)) for t in tags for a, b in re.findall(r"macosx_(\d+)_(\d+)_", t)]
        else:
            return ""
        if vers and min(vers) > best:  # a wheel with several tags runs on the oldest of them
            best, who = min(vers), w.name
    if who:
        kind = "glibc" if plat.startswith("linux") else "macOS"
        return f"needs {kind} >= {best[0]}.{best[1]} (because of {who})"
    return ""


def load_blender_ext(tool: Path):
    spec = importlib.util.spec_from_file_location("_blender_ext_tool", tool)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def human(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return str(n)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--platforms", nargs="+", default=["linux-x64"], metavar="PLATFORM",
                    help=f"Blender platforms to build for: {', '.join(PLATFORMS)} (default linux-x64); "
                         "comma-separated also works")
    ap.add_argument("--blender", nargs="+", default=list(GENERATIONS), metavar="GENERATION",
                    help="Blender generations to build for: " + ", ".join(
                        f"{k} (Blender {g['label']}, Python {g['python']})" for k, g in GENERATIONS.items())
                    + " (default all); `this` = the generation of this Python's bpy")
    ap.add_argument("--out", default="dist", help="directory for the zips (default dist)")
    ap.add_argument("--wheel-cache", default=None,
                    help="download cache, one folder per platform (default build/wheels of the repository)")
    ap.add_argument("--stage-dir", default=None,
                    help="where the staged copies go, one folder per platform (default build/extension of "
                         "the repository)")
    ap.add_argument("--requirements", default=None,
                    help="pins used as pip constraints for every generation built (default: each "
                         "generation's own: " + ", ".join(f"{g['requirements']} for {g['label']}"
                                                          for g in GENERATIONS.values()) + ")")
    ap.add_argument("--blender-ext", default=None,
                    help="path of Blender's blender_ext.py (default: the one inside the installed bpy)")
    args = ap.parse_args(argv)

    platforms: list[str] = []
    for p in args.platforms:
        for q in p.replace(",", " ").split():
            if q not in PLATFORMS:
                ap.error(f"unknown platform {q!r}; choose from {', '.join(PLATFORMS)}")
            if q not in platforms:
                platforms.append(q)
    gens: list[str] = []
    for g in args.blender:
        for q in g.replace(",", " ").split():
            q = generation_of_python(sys.version_info) if q == "this" else q
            if q not in GENERATIONS:
                ap.error(f"unknown Blender generation {q!r}; choose from {', '.join(GENERATIONS)} or this")
            if q not in gens:
                gens.append(q)
    # Paths given on the command line are relative to the current directory.
    out = Path(args.out).resolve()
    cache = Path(args.wheel_cache).resolve() if args.wheel_cache else ROOT / "build" / "wheels"
    stage_root = Path(args.stage_dir).resolve() if args.stage_dir else STAGE
    requirements = {g: Path(args.requirements or ROOT / GENERATIONS[g]["requirements"]).resolve() for g in gens}
    if ROOT == stage_root or ROOT.is_relative_to(stage_root):
        ap.error(f"--stage-dir {stage_root}: the staged copies would replace the source")

    t0 = time.perf_counter()
    try:
        tool, tags = find_blender_tool(args.blender_ext)
        log(f"Blender extension tool: {tool}")
        tag_args = ["--valid-tags", str(tags) if tags else ""]
        # The source manifest first: a manifest mistake should not wait for downloads.
        log(run_blender_tool(tool, ["validate", str(ROOT), *tag_args], f"validate {ROOT / MANIFEST}"))
        for r in requirements.values():
            if not r.is_file():
                raise BuildError(f"{r}: not found (the pins used as pip constraints)")
        skip = bundled_with_blender()
        log(f"left out of every zip (Blender ships them): {', '.join(sorted(skip))}")

        check_source()
        targets = [(gen, plat) for gen in gens for plat in platforms]
        wheels = {t: wheels_for_platform(t[1], t[0], cache, requirements[t[0]], skip) for t in targets}
        mod = load_blender_ext(tool)
        out.mkdir(parents=True, exist_ok=True)
        zips = []
        for gen, plat in targets:
            what = f"{plat}, Blender {GENERATIONS[gen]['label']}"
            staged = stage(plat, gen, wheels[gen, plat], mod, stage_root)
            log(f"{what}: staged {staged} with {len(wheels[gen, plat])} wheels")
            log(run_blender_tool(tool, ["validate", str(staged), *tag_args], f"{what}: validate the staged copy"))
            built = staged.with_name(staged.name + ".out")
            shutil.rmtree(built, ignore_errors=True)
            built.mkdir(parents=True)
            log(run_blender_tool(tool, ["build", "--split-platforms", "--source-dir", str(staged),
                                        "--output-dir", str(built), *tag_args], f"{what}: build"))
            manifest = tomllib.loads((staged / MANIFEST).read_text())
            made = built / f"{manifest['id']}-{manifest['version']}-{plat.replace('-', '_')}.zip"
            if not made.is_file():
                raise BuildError(f"{what}: Blender's tool reported success but {made} is missing")
            z = out / zip_name(manifest["id"], manifest["version"], gen, plat)
            os.replace(made, z)
            shutil.rmtree(built, ignore_errors=True)
            run_blender_tool(tool, ["validate", str(z), *tag_args], f"{what}: validate {z.name}")
            zips.append((gen, plat, z))
        print()
        for gen, plat, z in zips:
            with zipfile.ZipFile(z) as zf:
                n_wheels = sum(1 for n in zf.namelist() if n.startswith("wheels/") and n.endswith(".whl"))
            g = GENERATIONS[gen]
            note = min_os(plat, wheels[gen, plat])
            print(f"{z}  {human(z.stat().st_size)}  (Blender {g['min']} to "
                  + (f"below {g['max']}" if g["max"] else "newer") + f", CPython {g['python']}, {n_wheels} wheels"
                  + (f"; {note}" if note else "") + ")")
        log(f"done in {time.perf_counter() - t0:.1f} s")
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
