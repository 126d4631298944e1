#!/usr/bin/env bash
# make setup: create .venv with the pinned stack; install the system libraries it needs.
#   tools/setup.sh          .venv:        Python 3.13, bpy 5.2.3 (Blender 5.2 LTS), numpy 2 (requirements.txt)
#   tools/setup.sh compat   .venv-compat: Python 3.11, bpy 5.0.1 (Blender 4.2 LTS to 5.0) (requirements-compat.txt)
# Idempotent: a second run only checks. Run as root to let it apt-get what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-main}" in
  main) VENV=.venv; PYVER=3.13; REQS=requirements.txt; WHAT="bpy 5.2.3 (Blender 5.2 LTS as a module)" ;;
  compat) VENV=.venv-compat; PYVER=3.11; REQS=requirements-compat.txt; WHAT="bpy 5.0.1 (Blender 4.2-5.0 generation)" ;;
  *) echo "tools/setup.sh: unknown environment '$1' (expected: main or compat)" >&2; exit 2 ;;
esac

# The Python of that bpy: on PATH, or in a pyenv installation (whose shim may point elsewhere).
is_py() { [ -x "$1" ] && "$1" -c "import sys; sys.exit(sys.version_info[:2] != tuple(map(int, '$PYVER'.split('.'))))" 2>/dev/null; }
PY=""
for cand in "$(command -v "python$PYVER" 2>/dev/null || true)" "${PYENV_ROOT:-$HOME/.pyenv}"/versions/"$PYVER"*/bin/"python$PYVER" \
            /usr/local/bin/"python$PYVER" /usr/bin/"python$PYVER" "$(command -v python3 2>/dev/null || true)"; do
  if [ -n "$cand" ] && is_py "$cand"; then PY=$cand; break; fi
done
if [ -z "$PY" ]; then
  echo "make setup: needs Python $PYVER for $WHAT; install python$PYVER (or pyenv install $PYVER) and rerun" >&2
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
want=$(cat "$REQS" pyproject.toml | sha256sum | cut -c1-16)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$VENV/bin/turntable-scanner" ]; then
  echo "make setup: $VENV is up to date"
  exit 0
fi
if [ -x "$VENV/bin/python" ] && ! is_py "$VENV/bin/python"; then
  echo "make setup: $VENV was made with another Python; making it again with $PY"
  rm -rf "$VENV"
fi
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -r "$REQS"
"$VENV/bin/python" -m pip install -q --no-deps -e . > "$VENV/.editable-install.log" 2>&1 || { cat "$VENV/.editable-install.log"; exit 1; }
"$VENV/bin/python" -c "import sys, bpy, numpy, open3d, pyvista, scipy, skimage, tifffile; print(f'make setup: $VENV ready: Python {sys.version.split()[0]}, bpy', bpy.app.version_string, '- numpy', numpy.__version__, '- open3d', open3d.__version__)"
echo "$want" > "$stamp"
