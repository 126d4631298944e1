"""The benchmark runs end to end on a tiny workload (CI proves it works; no test depends on a time)."""

import json

import pytest


def test_tiny_bench_writes_every_stage_and_reuses_its_workload(tmp_path):
    from turntable_scanner.addon import cli
    out = tmp_path / "bench"
    assert cli.run(["bench", "--tiny", "--out", str(out)]) == cli.EXIT_OK
    bench = json.loads((out / "bench.json").read_text())
    assert bench["format"] == "turntable-bench" and bench["machine"]["cores"] >= 1
    w = bench["workload"]
    assert (w["poses"], w["frames"], w["reused"]) == (2, 24, False)
    assert [r["preset"] for r in bench["presets"]] == ["default", "report-2020"]
    for r in bench["presets"]:
        assert r["frames"] == 48 and r["reconstruct_s"] > 0 and r["peak_memory_mb"] > 0
        assert set(r["stages_s"]) == {"decode", "detect", "triangulate", "filter", "normals", "register", "mesh",
                                      "evaluate"}
        assert r["stages_s"]["register"] > 0 and r["forward_pct"] > 50  # two poses were registered and merged
    assert bench["ratio_report2020_over_default"] > 0
    assert bench["in_process_frame"]["frames"] > 0 and bench["in_process_frame"]["mean_ms"] > 0
    assert bench["evaluate"]["truth_faces"] > 5000 and bench["evaluate"]["seconds"] > 0
    assert "| default |" in (out / "bench.md").read_text()
    assert bench["ratio_rounds"] == [round(bench["presets"][1]["reconstruct_s"] / bench["presets"][0]["reconstruct_s"], 3)]
    assert bench["wait"] is None and bench["wait_ratio"] is None  # no Eevee timing yet
    # an earlier `bench --eevee(-only)`'s eevee.json is reused: its wait and wait_ratio reach bench.json
    def entry(preset, frames, per_frame):
        return {"preset": preset, "object": "suzanne", "poses": 3, "frames_per_pose": frames, "frames": 3 * frames,
                "image": [960, 540], "samples": 1, "seconds_per_frame_by_pose": [per_frame] * 3,
                "seconds_per_frame": per_frame, "shader_compile_s": 1.0, "render_s": 1.0 + 3 * frames * per_frame,
                "device": "llvmpipe"}
    wait = {"before": entry("dense", 400, 4.0), "after": entry("default", 200, 1.0), "wait_ratio": 7.98}
    (out / "eevee.json").write_text(json.dumps({"wait": wait}))
    # rounds: the presets in turn, each preset's median round and the median of the rounds' ratios
    assert cli.run(["bench", "--tiny", "--out", str(out), "--rounds", "3"]) == cli.EXIT_OK
    bench = json.loads((out / "bench.json").read_text())
    assert bench["workload"]["reused"] is True
    assert bench["wait"] == wait and bench["wait_ratio"] == 7.98
    assert bench["user_wait"]["render_s"] == 601.0  # the default's measured wait, with this run's reconstruction
    default, report = bench["presets"]
    assert len(default["rounds_s"]) == len(report["rounds_s"]) == 3
    assert default["reconstruct_s"] == sorted(default["rounds_s"])[1]
    assert bench["ratio_rounds"] == [round(a / b, 3) for a, b in zip(report["rounds_s"], default["rounds_s"])]
    assert bench["ratio_report2020_over_default"] == round(sorted(bench["ratio_rounds"])[1], 2)
    assert "median of 3 rounds" in (out / "bench.md").read_text()


@pytest.mark.render
def test_eevee_timing_compares_each_variant_with_the_reference_stripe():
    from turntable_scanner.addon.eevee_bench import VARIANTS, eevee_timing
    from turntable_scanner.core.presets import load_preset, with_overrides
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 8})
    result = eevee_timing(preset, angles=(0.0,), variants=VARIANTS[:1] + VARIANTS[2:3])
    ref, fast = result["variants"]
    assert ref["name"] == "reference-16-samples" and fast["name"] == "default"
    assert ref["points"] > 0 and fast["points"] > 0 and ref["seconds_per_frame"] > 0
    assert fast["stripe_rms_px"] is not None and 0 <= fast["rows_differing_pct"] <= 100


@pytest.mark.render
def test_frame_formats_and_resolutions_are_timed_read_back_and_compared():
    from turntable_scanner.addon.eevee_bench import FORMATS, frame_format_timing, resolution_timing
    from turntable_scanner.core.presets import load_preset, with_overrides
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 8, "capture.samples": 1})
    formats = frame_format_timing(preset, angles=(0.0,), formats=FORMATS[:2], read_repeats=2)["formats"]
    none, deflate = formats
    assert (none["name"], deflate["name"]) == ("tiff16-none", "tiff16-deflate")
    assert none["bytes_per_frame"] > deflate["bytes_per_frame"] > 0  # deflate shrinks a mostly dark frame
    assert none["read_ms"] > 0 and deflate["points"] == none["points"] > 0
    assert deflate["stripe_rms_px"] == 0.0  # lossless: the same stripe
    res = resolution_timing(preset, percents=(5, 8), angles=(0.0,))
    assert [r["image"] for r in res["resolutions"]] == [[96, 54], [153, 86]]  # as a scan at 5 and 8 % (core.rig_geometry.image_size)
    assert res["first_frame_s"] > 0 and all(r["seconds_per_frame"] > 0 for r in res["resolutions"])
