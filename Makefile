# Turntable Scanner. `make demo` and `make test` are the two commands a new user needs.
# .venv: Python 3.13 with bpy 5.2.3 (Blender 5.2 LTS); .venv-compat: Python 3.11 with bpy 5.0.1
# (the Blender 4.2 LTS-5.0 generation), for `make test-compat`.
VENV := .venv
BIN := $(VENV)/bin
COMPAT_BIN := .venv-compat/bin
PLATFORMS ?= linux-x64
BLENDERS ?= 4.2 5.1

.PHONY: setup setup-compat demo test test-compat extension compare meshers poses bench capture-sweep clean

setup:
	@bash tools/setup.sh

setup-compat:
	@bash tools/setup.sh compat

demo: setup
	rm -rf out/demo
	$(BIN)/turntable-scanner scan suzanne --out out/demo --preset demo --heatmap

test: setup
	@$(BIN)/python -m pytest; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

# Blender 4.2 LTS-5.0 (Python 3.11, bpy 5.0.1): the extension zip of that generation built, installed
# in a sandbox and used (Create Rig, two-pose Scan, Import Result), and a smoke subset of the suite.
COMPAT_TESTS := tests/core/test_core_without_bpy.py tests/addon/test_extension_install.py \
	tests/addon/test_cli.py::test_poses_flag_scans_registers_and_reports_each_pose \
	tests/addon/test_capture.py::test_eevee_scan_end_to_end_and_resume \
	tests/operators/test_scan_operators.py tests/operators/test_ui.py::test_every_panel_draws \
	tests/operators/test_ui.py::test_two_pose_scan_from_the_panel_cancelled_in_its_second_pose_resumes_to_the_uninterrupted_result

test-compat: setup-compat
	@$(COMPAT_BIN)/python -c "import bpy, sys; print('make test-compat: Python', sys.version.split()[0], '- bpy', bpy.app.version_string)"
	$(COMPAT_BIN)/python -m pytest $(COMPAT_TESTS)

# One zip per Blender generation (BLENDERS: 4.2 = Blender 4.2-5.0, 5.1 = Blender 5.1 and newer) and platform.
extension: setup
	$(BIN)/python tools/build_extension.py --platforms $(PLATFORMS) --blender $(BLENDERS) --out dist

clean:
	rm -rf out dist build .pytest_cache

# docs/accuracy.md's tables: Suzanne and the six test meshes (three are +Y up), one pose, on the same
# frames (analytic renderer, 400 frames at 1152x648; rendered once, about 4 minutes an object on
# 2 cores, then reused). `compare`: default vs report-2020; `meshers`: the default with each mesher.
MESHES := suzanne $(addprefix tests/data/meshes/,bowl_birdBath_ggg.ply bust_demosthenes_lowres.ply@+Y \
	bust_nefertiti_hack.ply@+Y figurine_owl_ggg.ply skull_yahoojapan.ply@+Y vase_blackVase_ggg.ply)

compare: setup
	$(BIN)/turntable-scanner compare $(MESHES) --out out/compare --frames 400 --resolution 60

meshers: setup
	$(BIN)/turntable-scanner compare $(MESHES) --out out/compare --frames 400 --resolution 60 --presets default \
		--meshers poisson grid ball_pivoting alpha --table meshers

# The benchmark: Suzanne in 3 poses x 400 frames at 1152x648 (analytic renderer; rendered once into
# out/bench/workload, about 10 minutes on 2 cores, then reused), reconstructed with default and
# report-2020 in fresh processes; in-process frame cost; evaluate on 200k vertices vs 100k faces;
# Eevee seconds per frame setting by setting. Writes out/bench/bench.json and bench.md.
bench: setup
	$(BIN)/turntable-scanner bench --out out/bench --eevee

# docs/multipose.md's table: every object scanned with --poses auto (analytic renderer, 400
# frames a pose at 50 % resolution, 960x540), registered from the nominal poses, merged, meshed:
# the seven meshes above and the procedural objects (core/procedural.py, written to out/objects).
# Each object's exit code goes to out/poses/NAME/exit_code (3: flagged; the table shows it).
POSES_CAPTURE := --engine raycast --poses auto --frames 400 --resolution 50
PROCEDURAL := vase_revolution vase_ribbed20 vase_ribbed10_uneven vase_revolution_mark column_fluted12_knob bar_lying \
	relief_plaque shell_open

poses: setup
	$(BIN)/python tools/procedural_objects.py out/objects $(PROCEDURAL)
	@for m in $(MESHES) $(addprefix out/objects/,$(addsuffix .ply,$(PROCEDURAL))); do f=$${m%@*}; up=+Z; \
		case $$m in *@*) up=$${m#*@};; esac; n=$$(basename $${f%.*}); rm -rf out/poses/$$n; \
		$(BIN)/turntable-scanner scan $$f --up $$up --out out/poses/$$n $(POSES_CAPTURE); \
		echo $$? > out/poses/$$n/exit_code; done
	$(BIN)/python tools/poses_table.py out/poses

# docs/performance.md's capture table (frames a turn x resolution): Suzanne and two shared meshes,
# --poses auto, analytic renderer, default preset; 400 frames at each resolution, 200 and 100 from
# the same frames (reconstruct --image-skip 2/4), 300 at 50 %. Hours on 2 cores; reruns continue.
# The Eevee column needs out/bench/eevee.json from `make bench` (bench --eevee).
SWEEP_OBJECTS := suzanne tests/data/meshes/vase_blackVase_ggg.ply tests/data/meshes/bust_demosthenes_lowres.ply@+Y

capture-sweep: setup
	$(BIN)/python tools/capture_sweep.py run out/sweep $(SWEEP_OBJECTS) --resolutions 50 60 30 --frames 300
	$(BIN)/python tools/capture_sweep.py table out/sweep --eevee out/bench/eevee.json
