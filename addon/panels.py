"""The Scanner tab in the 3D view sidebar: presets and output on top; Rig, Calibrate, Scan,
Reconstruct, Results and Teaching panels below."""

from __future__ import annotations

import bpy


def _rig_numbers():
    """Turntable diameter and camera distance of the rig in the scene (None without a rig)."""
    from .rig import CAMERA, TURNTABLE, rig_target
    if rig_target() is None:
        return None
    disc = bpy.data.objects.get(TURNTABLE + " Disc")
    cam = bpy.data.objects.get(CAMERA)
    target = rig_target()
    d = (cam.matrix_world.translation - target.matrix_world.translation).length if cam else 0.0
    return (2.0 * disc.scale.x if disc else 0.0), d


class _Base:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Scanner"


class VIEW3D_PT_turntable_scanner(_Base, bpy.types.Panel):
    bl_label = "Turntable Scanner"

    def draw(self, context):
        s = context.scene.turntable_scanner
        col = self.layout.column()
        row = col.row(align=True)
        row.prop(s, "preset", text="Preset")
        row.menu("SCANNER_MT_presets", text="", icon="PRESET")
        row.operator("scanner.save_preset", text="", icon="ADD")
        col.prop(s, "output_dir")
        col.operator("scanner.create_rig", icon="CAMERA_DATA")


class VIEW3D_PT_turntable_scanner_rig(_Base, bpy.types.Panel):
    bl_label = "Rig"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        lay.use_property_split = True
        box = lay.box()
        box.label(text="Turntable", icon="MESH_CYLINDER")
        box.prop(s, "turntable_margin", text="Diameter (x object)")
        box.prop(s, "frames")
        box = lay.box()
        box.label(text="Laser", icon="LIGHT_SPOT")
        box.prop(s, "laser_angle_deg", text="Position (deg)")
        box.prop(s, "stripe_width_px", text="Line Width (px)")
        box.prop(s, "laser_irradiance")
        box.prop(s, "laser_color")
        box.prop(s, "lasers")
        box = lay.box()
        box.label(text="Camera", icon="CAMERA_DATA")
        row = box.row(align=True)
        row.prop(s, "resolution_x", text="X")
        row.prop(s, "resolution_y", text="Y")
        box.prop(s, "resolution_percent")
        box.prop(s, "focal_mm")
        box.prop(s, "camera_margin", text="Distance (x fit)")
        box.prop(s, "camera_elevation_deg", text="Elevation (deg)")
        numbers = _rig_numbers()
        if numbers is None:
            lay.label(text="No rig yet: select a mesh, Create Rig", icon="INFO")
        else:
            lay.label(text=f"Turntable {numbers[0]:.3g}, camera at {numbers[1]:.3g} (scene units)", icon="INFO")


class VIEW3D_PT_turntable_scanner_scan(_Base, bpy.types.Panel):
    bl_label = "Scan"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        col = lay.column()
        col.use_property_split = True
        col.prop(s, "engine")
        col.prop(s, "samples")
        col.prop(s, "frames", text="Frames")
        col.prop(s, "poses")
        col.prop(s, "laser_off")
        col.prop(s, "live_preview")
        row = lay.row(align=True)
        row.enabled = not s.scan_running
        row.operator("scanner.scan", icon="RENDER_ANIMATION")
        row.operator("scanner.scan", text="Resume", icon="FILE_REFRESH").resume = True
        if s.scan_running or s.scan_status:
            lay.progress(factor=s.scan_progress, type="BAR", text=s.scan_status or "")
            if s.scan_running:
                lay.label(text="Esc stops; the frames so far are kept", icon="CANCEL")


class VIEW3D_PT_turntable_scanner_calibrate(_Base, bpy.types.Panel):
    """The chessboard calibration of the rig (addon.calibration_rig) and its scores; its result
    for the Scan."""
    bl_label = "Calibrate"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        box = lay.box()
        box.use_property_split = True
        box.label(text="Pattern", icon="TEXTURE")
        row = box.row(align=True)
        row.prop(s, "calib_columns", text="Corners")
        row.prop(s, "calib_rows", text="")
        box.prop(s, "calib_square")
        box.prop(s, "calib_views")
        box.prop(s, "calib_sweep_deg")
        box.prop(s, "calib_held")
        box.prop(s, "calib_samples")
        row = lay.row()
        row.enabled = not (s.calib_running or s.scan_running)
        row.operator("scanner.calibrate", icon="GRID")
        if s.calib_running or s.calib_status:
            lay.progress(factor=s.calib_progress, type="BAR", text=s.calib_status or "")
            if s.calib_running:
                lay.label(text="Esc stops", icon="CANCEL")
        if len(s.calibration_scores):
            box = lay.box()
            grid = box.grid_flow(columns=3, even_columns=True)
            for head in ("Score", "Value", "Bar"):
                grid.label(text=head)
            for r in s.calibration_scores:
                grid.label(text=r.name.replace("_", " "))
                grid.label(text=f"{r.value:.4g}", icon="CHECKMARK" if r.ok else "ERROR")
                grid.label(text=f"{r.bar:g}" if r.bar >= 0 else "-")
        col = lay.column()
        col.prop(s, "calibration_file", text="")
        row = col.row()
        row.enabled = bool(s.calibration_file)
        row.prop(s, "use_calibration")


class VIEW3D_PT_turntable_scanner_realistic(_Base, bpy.types.Panel):
    """What a real scanner suffers (core.sensor_effects): the same settings for Eevee, Cycles and
    the analytic renderer."""
    bl_label = "Realistic Capture"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        lay.use_property_split = True
        box = lay.box()
        box.label(text="Sensor", icon="CAMERA_DATA")
        box.prop(s, "sensor_full_well_e", text="Full Well (e-)")
        box.prop(s, "sensor_read_noise_e", text="Read Noise (e-)")
        box.prop(s, "sensor_gain")
        box.prop(s, "blur_px", text="Defocus Blur (px)")
        box.prop(s, "frame_format")
        if s.frame_format == "jpeg":
            row = box.row(align=True)
            row.prop(s, "jpeg_quality", text="Quality")
            row.prop(s, "jpeg_subsampling", text="")
        box = lay.box()
        box.label(text="Laser and Scene", icon="LIGHT_SPOT")
        box.prop(s, "speckle_contrast")
        box.prop(s, "speckle_grain_px", text="Grain (px)")
        box.prop(s, "line_width_jitter_px", text="Width Variation (px)")
        box.prop(s, "ambient")
        box.prop(s, "texture")
        if s.texture == "checker":
            row = box.row(align=True)
            row.prop(s, "texture_period_pct", text="Squares %")
            row.prop(s, "texture_contrast")
        box.prop(s, "effects_seed")
        box = lay.box()
        box.label(text="Calibration Error in scan.json", icon="ERROR")
        box.prop(s, "calib_focal_pct")
        row = box.row(align=True)
        row.prop(s, "calib_cx_px", text="Principal (px)")
        row.prop(s, "calib_cy_px", text="")
        box.prop(s, "calib_laser_tilt_deg", text="Laser Tilt (deg)")
        box.prop(s, "calib_laser_shift_mm", text="Laser Shift (mm)")
        box.prop(s, "calib_axis_tilt_deg", text="Axis Tilt (deg)")


class VIEW3D_PT_turntable_scanner_reconstruct(_Base, bpy.types.Panel):
    bl_label = "Reconstruct"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        lay.use_property_split = True
        box = lay.box()
        box.label(text="Detector", icon="IPO_EASE_IN_OUT")
        box.prop(s, "detector")
        box.prop(s, "threshold")
        if s.detector == "report2020":
            box.prop(s, "window")
        else:
            row = box.row(align=True)
            row.prop(s, "min_width", text="Width")
            row.prop(s, "max_width", text="")
            box.prop(s, "two_sided")
        row = box.row(align=True)
        row.prop(s, "pixel_skip", text="Skip Rows")
        row.prop(s, "image_skip", text="Frames")
        box = lay.box()
        box.label(text="Clean-up", icon="BRUSH_DATA")
        box.prop(s, "outlier_k")
        box.prop(s, "outlier_std")
        box.prop(s, "cluster_min_fraction")
        box.prop(s, "cluster_min_frames")
        box = lay.box()
        box.label(text="Mesher", icon="MESH_ICOSPHERE")
        box.prop(s, "mesher")
        if s.mesher == "poisson":
            box.prop(s, "poisson_depth")
            box.prop(s, "poisson_trim")
        elif s.mesher == "alpha":
            box.prop(s, "alpha")
        elif s.mesher == "grid":
            box.prop(s, "grid_max_edge")
        elif s.mesher == "delaunay":
            box.prop(s, "delaunay_alpha")
        row = lay.row(align=True)
        row.operator("scanner.reconstruct", icon="MOD_REMESH")
        row.operator("scanner.evaluate", icon="DRIVER_DISTANCE")


class VIEW3D_PT_turntable_scanner_results(_Base, bpy.types.Panel):
    bl_label = "Results"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        if s.forward_pct >= 0:
            box = lay.box()
            grid = box.grid_flow(columns=2, even_columns=True)
            for label, value in (("Forward", s.forward_pct), ("Backward", s.backward_pct),
                                 ("Total", s.total_pct), ("F-score 0.5 %", s.fscore_pct),
                                 ("Max fwd % of L", s.max_forward_pct_L)):
                grid.label(text=label)
                grid.label(text=f"{value:.2f}" if value >= 0 else "-")
        else:
            lay.label(text="No result yet: Scan, or Import Result", icon="INFO")
        if len(s.registration_poses) > 1:  # a multi-pose result: how each pose was registered
            box = lay.box()
            box.label(text="Registration")
            grid = box.grid_flow(columns=4, even_columns=True)
            for head in ("Pose", "Status", "RMSE % L", "Rot. err"):
                grid.label(text=head)
            for row in s.registration_poses:
                grid.label(text=row.scan)
                grid.label(text=row.status, icon="CHECKMARK" if row.status in ("ok", "reference") else "ERROR")
                grid.label(text=f"{row.rmse_pct_L:.3f}")
                grid.label(text=f"{row.rotation_error_deg:.2f} deg" if row.rotation_error_deg >= 0 else "-")
        lay.prop(s, "result_layout", text="")
        op = lay.operator("scanner.import_result", icon="IMPORT")
        op.layout = s.result_layout
        row = lay.row(align=True)
        row.prop(s, "truth_display", expand=True)
        row = lay.row(align=True)
        row.operator("scanner.toggle_truth", icon="HIDE_OFF")
        row.operator("scanner.toggle_legend", icon="COLOR", depress=s.show_legend)
        lay.operator("scanner.open_report", icon="URL")


class VIEW3D_PT_turntable_scanner_teaching(_Base, bpy.types.Panel):
    bl_label = "Teaching View"
    bl_parent_id = "VIEW3D_PT_turntable_scanner"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.turntable_scanner
        lay = self.layout
        row = lay.row(align=True)
        row.operator("scanner.teach_frame", text="", icon="TRIA_LEFT").step = -1
        row.prop(s, "teach_frame")
        row.operator("scanner.teach_frame", text="", icon="TRIA_RIGHT").step = 1
        row = lay.row(align=True)
        row.prop(s, "teach_rays")
        row.prop(s, "teach_live", text="", icon="UV_SYNC_SELECT")
        row = lay.row(align=True)
        row.operator("scanner.teach_frame", icon="VIEWZOOM").step = 0
        row.operator("scanner.teach_clear", icon="X")
        lay.label(text="Image, stripe pixels (green), rays, points")


CLASSES = (VIEW3D_PT_turntable_scanner, VIEW3D_PT_turntable_scanner_rig, VIEW3D_PT_turntable_scanner_calibrate,
           VIEW3D_PT_turntable_scanner_scan,
           VIEW3D_PT_turntable_scanner_realistic, VIEW3D_PT_turntable_scanner_reconstruct, VIEW3D_PT_turntable_scanner_results,
           VIEW3D_PT_turntable_scanner_teaching)
