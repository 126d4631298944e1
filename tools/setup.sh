#!/usr/bin/env bash
# make setup: create .venv with the pinned stack; install the system libraries it needs.
# Idempotent: a second run only checks. Run as root to let it apt-get what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv

# Python 3.11: the Python of bpy 5.0 (Blender 5.0 as a Python module).
PY=""
for cand in python3.11 python3 python; do
  if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
    PY=$(command -v "$cand"); break
  fi
done
if [ -z "$PY" ]; then
  echo "make setup: needs Python 3.11 (bpy 5.0.1 is built for it); install python3.11 and rerun" >&2
  exit 1
fi

# System libraries: open3d needs libusb-1.0; Blender as a module needs a few X/GL client libraries.
need_pkgs=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib libusb-1.0.so.0 || need_pkgs+=(libusb-1.0-0)
have_lib libX11.so.6 || need_pkgs+=(libx11-6)
have_lib libXrender.so.1 || need_pkgs+=(libxrender1)
have_lib libXxf86vm.so.1 || need_pkgs+=(libxxf86vm1)
have_lib libXfixes.so.3 || need_pkgs+=(libxfixes3)
have_lib libXi.so.6 || need_pkgs+=(libxi6)
have_lib libxkbcommon.so.0 || need_pkgs+=(libxkbcommon0)
have_lib libSM.so.6 || need_pkgs+=(libsm6)
have_lib libGL.so.1 || need_pkgs+=(libgl1)
have_lib libEGL.so.1 || need_pkgs+=(libegl1)
have_lib libgomp.so.1 || need_pkgs+=(libgomp1)
if [ ${#need_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "make setup: installing system packages: ${need_pkgs[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
  else
    echo "make setup: missing system libraries; run:  sudo apt-get install -y ${need_pkgs[*]}" >&2
    exit 1
  fi
fi

stamp=$VENV/.setup-stamp
want=$(cat requirements.txt pyproject.toml | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$VENV/bin/turntable-scanner" ]; then
  echo "make setup: .venv is up to date"
  exit 0
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -r requirements.txt
"$VENV/bin/python" -m pip install -q --no-deps -e . > "$VENV/.editable-install.log" 2>&1 || { cat "$VENV/.editable-install.log"; exit 1; }
"$VENV/bin/python" -c "import bpy, open3d, pyvista, scipy, skimage, tifffile; print('make setup: .venv ready: bpy', bpy.app.version_string, '- open3d', open3d.__version__)"
echo "$want" > "$stamp"
