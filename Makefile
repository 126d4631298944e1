# Turntable Scanner. `make demo` and `make test` are the two commands a new user needs.
VENV := .venv
BIN := $(VENV)/bin
PLATFORMS ?= linux-x64

.PHONY: setup demo test extension compare clean

setup:
	@bash tools/setup.sh

demo: setup
	rm -rf out/demo
	$(BIN)/turntable-scanner scan suzanne --out out/demo --preset demo --heatmap

test: setup
	@$(BIN)/python -m pytest; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

extension: setup
	$(BIN)/python tools/build_extension.py --platforms $(PLATFORMS) --out dist

clean:
	rm -rf out dist build .pytest_cache

# The README's table: Suzanne and the six test meshes, one pose, default vs report-2020 on the same
# frames (analytic renderer, 400 frames at 1152x648). About 5 minutes an object on 2 cores.
compare: setup
	$(BIN)/turntable-scanner compare suzanne $(addprefix tests/data/meshes/,bowl_birdBath_ggg.ply bust_demosthenes_lowres.ply@+Y bust_nefertiti_hack.ply@+Y figurine_owl_ggg.ply skull_yahoojapan.ply@+Y vase_blackVase_ggg.ply) --out out/compare
