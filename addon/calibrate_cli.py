"""`turntable-scanner calibrate MESH --out CAL`: a simulated calibration of the rig sized to MESH
(as `scan` sizes it) with the analytic renderer, written to CAL (core.calibration_output); and the
`scan --calibration CAL/calibration.json` step that writes a calibration into a scan's scan.json."""

from __future__ import annotations

import sys
from pathlib import Path


def add_calibrate_parser(sub) -> None:
    c = sub.add_parser("calibrate", help="calibrate the rig sized to a mesh from rendered chessboard frames (OpenCV), "
                                         "scored against the rendered rig")
    c.add_argument("mesh", metavar="MESH", help="PLY/OBJ/STL/glTF file, or 'suzanne': the rig is sized to it as `scan` "
                                                "sizes it")
    c.add_argument("--out", required=True, type=Path, help="calibration directory (created): calibration.json, "
                                                           "calibration.html, default.config.json, settings.json, frames/")
    c.add_argument("--preset", default="default", help="preset name or .json path (its rig and capture effects)")
    c.add_argument("--engine", default="raycast", choices=("raycast",),
                   help="renderer of the calibration frames (raycast: the analytic renderer)")
    c.add_argument("--resolution", type=int, metavar="PCT", help="resolution percentage of the preset's image size")
    c.add_argument("--units", default="auto", choices=("auto", "m", "cm", "mm", "in"), help="the mesh's length unit")
    c.add_argument("--up", default="+Z", choices=("+X", "-X", "+Y", "-Y", "+Z", "-Z"), help="the mesh's up axis")
    c.add_argument("--views", type=int, default=13, help="turntable views of the sweep (default 13)")
    c.add_argument("--sweep", type=float, default=60.0, metavar="DEG",
                   help="the sweep's angles either side of the camera (default 60)")
    c.add_argument("--laser-max", type=float, default=30.0, metavar="DEG",
                   help="laser frames at the sweep's angles within this of the camera (default 30)")
    c.add_argument("--no-held", action="store_true", help="no hand-held views (turntable views only)")
    c.add_argument("--corners", default="sb", choices=("sb", "subpix"),
                   help="corner detector: sb (findChessboardCornersSB, default) or subpix (findChessboardCorners + "
                        "cornerSubPix)")
    c.add_argument("--columns", type=int, default=9, help="inner corners along a row (default 9)")
    c.add_argument("--rows", type=int, default=6, help="inner corners along a column (default 6)")


def calibrate(args) -> int:
    from ..core.calibration_capture import CapturePlan, pattern_for
    from ..core.calibration_output import calibrate_mesh
    from ..core.calibration_score import judge
    from ..core.presets import load_preset, with_overrides
    from ..core.rig_geometry import place_on_turntable
    from .capture import load_checked_mesh
    preset = with_overrides(load_preset(args.preset), **{"capture.resolution_percent": args.resolution})
    mesh, check = load_checked_mesh(args.mesh, args.up, args.units)
    _, radius, height = place_on_turntable(mesh)
    plan = CapturePlan(views=args.views, sweep_deg=args.sweep, laser_max_deg=args.laser_max,
                       **({"held": ()} if args.no_held else {}))
    pattern = pattern_for(radius, height, args.columns, args.rows)
    name = "suzanne" if args.mesh.lower() == "suzanne" else Path(args.mesh).stem
    data, result = calibrate_mesh(mesh, args.out, preset, plan, pattern, check["units"], args.corners, sys.stderr, name)
    for s in result.skipped:
        print(f"turntable-scanner: warning: {s['frame']}: {s['reason']} (skipped)", file=sys.stderr)
    print(f"Calibration in {args.out / 'calibration.json'} (and calibration.html, default.config.json, settings.json)")
    for k, (v, bar, ok) in judge(data["scores"]).items():
        print(f"  {k:26s} {v:9.4f}   bar {bar:g}{'' if ok else '   OVER'}")
    print(f"  {'distortion_px':26s} {data['scores']['distortion_px']:9.4f}")
    return 0


def apply_to_scan(report: dict, calibration: Path) -> list:
    """Write the calibration into every scan directory a `scan --no-reconstruct` made."""
    from ..core.calibration_output import apply_calibration
    return [apply_calibration(d, calibration) for d in report.get("scan_dirs") or [report["scan_dir"]]]
