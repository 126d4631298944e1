"""The benchmark's account of the user's whole wait (render, reconstruction, evaluation)."""

from turntable_scanner.core.bench import REPORT_2020_PUBLISHED, markdown, user_wait


def _bench(eevee):
    default = {"preset": "default", "reconstruct_s": 20.0, "frames": 1200, "frames_per_s": 60.0,
               "stages_s": {s: 0.5 for s in ("decode", "detect", "triangulate", "filter", "normals", "register", "mesh",
                                             "evaluate")},
               "peak_memory_mb": 500.0, "forward_pct": 100.0, "backward_pct": 88.0}
    workload = {"object": "suzanne", "poses": 3, "frames": 400, "image": [1152, 648], "frame_format": "TIFF"}
    return default, workload, {"format": "turntable-bench", "machine": {"cpu": "x", "cores": 2}, "workload": workload,
                               "presets": [default], "ratio_report2020_over_default": None,
                               "in_process_frame": {"mean_ms": 3.0, "detect_p95_ms": 4.0, "frames": 60},
                               "evaluate": {"mesh_vertices": 1, "truth_faces": 1, "seconds": 0.5}, "eevee": eevee,
                               "user_wait": user_wait(default, eevee, workload),
                               "report_2020_published": REPORT_2020_PUBLISHED}


def test_user_wait_is_render_plus_shader_compilation_once_plus_reconstruction_and_evaluation():
    eevee = {"image": [1152, 648], "variants": [{"name": "rig-4-samples", "seconds_per_frame": 5.0, "description": "d"}],
             "resolutions": {"samples": 4, "first_frame_s": 40.0,
                             "resolutions": [{"resolution_pct": 60, "image": [1152, 648], "seconds_per_frame": 5.0}]}}
    default, workload, bench = _bench(eevee)
    u = bench["user_wait"]
    assert u["frames"] == 1200 and u["shader_compile_s"] == 35.0
    assert u["render_s"] == 1200 * 5.0 + 35.0 and u["total_s"] == round(6035.0 + 20.0 + 0.5, 1)
    assert 99 < u["render_share_pct"] < 100
    md = markdown(bench)
    assert "shader compilation 35.0 s once" in md and "for ONE pose (Suzanne 101.0 s)" in md and "| 60 | 1152x648 | 5.00 |" in md


def test_without_eevee_timing_there_is_no_user_wait():
    default, workload, bench = _bench(None)
    assert bench["user_wait"] is None and user_wait(default, {"variants": []}, workload) is None
    assert "What a user waits for" not in markdown(bench)
