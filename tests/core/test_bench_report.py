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


def _wait(preset, frames, per_frame, compile_s, samples):
    return {"preset": preset, "object": "suzanne", "poses": 3, "frames_per_pose": frames, "frames": 3 * frames,
            "image": [960, 540], "samples": samples, "seconds_per_frame_by_pose": [per_frame] * 3,
            "seconds_per_frame": per_frame, "shader_compile_s": compile_s,
            "render_s": round(compile_s + 3 * frames * per_frame, 1), "device": "llvmpipe (Mesa)"}


def test_user_wait_is_the_default_presets_measured_render_plus_reconstruction_and_evaluation():
    wait = {"before": _wait("dense", 400, 4.0, 15.0, 4), "after": _wait("default", 200, 1.0, 15.0, 1),
            "wait_ratio": round((15.0 + 4800.0) / (15.0 + 600.0), 2)}
    eevee = {"image": [1152, 648], "variants": [{"name": "default", "seconds_per_frame": 1.0, "description": "d"}],
             "resolutions": {"samples": 1, "first_frame_s": 16.0,
                             "resolutions": [{"resolution_pct": 60, "image": [1152, 648], "seconds_per_frame": 1.2}]},
             "wait": wait}
    default, workload, bench = _bench(eevee)
    u = bench["user_wait"]
    assert u["frames"] == 600 and u["shader_compile_s"] == 15.0 and u["eevee_seconds_per_frame"] == 1.0
    assert u["render_s"] == 615.0 and u["total_s"] == round(615.0 + 20.0 + 0.5, 1)
    assert 96 < u["render_share_pct"] < 97
    md = markdown(bench)
    assert "shader compilation 15.0 s once" in md and "for ONE pose (Suzanne 101.0 s)" in md and "| 60 | 1152x648 | 1.20 |" in md
    assert "| dense | 3 x 400 | 960x540 | 4 | 4.00 / 4.00 / 4.00 | 15.0 | 4815 |" in md
    assert "| default | 3 x 200 | 960x540 | 1 | 1.00 / 1.00 / 1.00 | 15.0 | 615 |" in md
    assert "wait_ratio (dense / default): 7.83" in md and "llvmpipe" in md


def test_without_eevee_timing_there_is_no_user_wait():
    default, workload, bench = _bench(None)
    assert bench["user_wait"] is None and user_wait(default, {"variants": []}, workload) is None
    assert "What a user waits for" not in markdown(bench)
