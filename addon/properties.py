"""Scanner settings: one PropertyGroup on the Scene (`scene.turntable_scanner`).

Every preset value the panels show is a property here, tied to its preset key by FIELDS. Loading a
preset sets the properties (`apply_preset`); a scan runs the preset the properties make
(`preset_dict`). Editing a rig or capture setting re-applies the settings to the rig in the scene.
"""

from __future__ import annotations

from contextlib import contextmanager

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, StringProperty)

from ..core.presets import load_preset
from .compat import BLEND_RELATIVE_PATH

_DEFAULT = load_preset("default")  # property defaults: the default preset, else the core's own default


def _d(section: str, key: str, fallback):
    return _DEFAULT[section].get(key, fallback)


# property name -> preset key (section.key)
FIELDS = {
    "frames": "capture.frames", "resolution_x": "capture.resolution_x", "resolution_y": "capture.resolution_y",
    "resolution_percent": "capture.resolution_percent", "engine": "capture.engine", "samples": "capture.samples",
    "laser_off": "capture.laser_off", "poses": "capture.poses",
    "focal_mm": "rig.focal_mm", "sensor_mm": "rig.sensor_mm", "laser_angle_deg": "rig.laser_angle_deg",
    "camera_elevation_deg": "rig.camera_elevation_deg", "camera_margin": "rig.margin",
    "stripe_width_px": "rig.stripe_width_px", "laser_irradiance": "rig.laser_irradiance",
    "laser_color": "rig.laser_color", "ambient": "rig.ambient", "albedo": "rig.albedo",
    "turntable_margin": "rig.turntable_margin",
    "detector": "reconstruct.detector", "threshold": "reconstruct.threshold", "window": "reconstruct.window",
    "min_width": "reconstruct.min_width", "max_width": "reconstruct.max_width", "two_sided": "reconstruct.two_sided",
    "pixel_skip": "reconstruct.pixel_skip", "image_skip": "reconstruct.image_skip",
    "floor_margin_pct": "reconstruct.floor_margin_pct", "outlier_k": "reconstruct.outlier_k",
    "outlier_std": "reconstruct.outlier_std", "statistical_k": "reconstruct.statistical_k",
    "cluster_min_fraction": "reconstruct.cluster_min_fraction",
    "cluster_min_frames": "reconstruct.cluster_min_frames", "normal_k": "reconstruct.normal_k",
    "mesher": "reconstruct.mesher", "poisson_depth": "reconstruct.poisson_depth",
    "poisson_trim": "reconstruct.poisson_trim", "alpha": "reconstruct.alpha",
    "grid_max_edge": "reconstruct.grid_max_edge", "delaunay_alpha": "reconstruct.delaunay_alpha",
    "lasers": "rig.lasers",
    # realistic capture (core.sensor_effects; docs/realistic.md)
    "frame_format": "capture.frame_format", "jpeg_quality": "capture.jpeg_quality",
    "jpeg_subsampling": "capture.jpeg_subsampling", "blur_px": "capture.blur_px",
    "sensor_full_well_e": "capture.sensor_full_well_e", "sensor_read_noise_e": "capture.sensor_read_noise_e",
    "sensor_gain": "capture.sensor_gain", "speckle_contrast": "capture.speckle_contrast",
    "speckle_grain_px": "capture.speckle_grain_px", "line_width_jitter_px": "capture.line_width_jitter_px",
    "effects_seed": "capture.effects_seed", "texture": "capture.texture",
    "texture_period_pct": "capture.texture_period_pct", "texture_contrast": "capture.texture_contrast",
    "calib_focal_pct": "capture.calib_focal_pct", "calib_cx_px": "capture.calib_cx_px",
    "calib_cy_px": "capture.calib_cy_px", "calib_laser_tilt_deg": "capture.calib_laser_tilt_deg",
    "calib_laser_shift_mm": "capture.calib_laser_shift_mm", "calib_axis_tilt_deg": "capture.calib_axis_tilt_deg",
}
RIG_SECTIONS = ("capture", "rig")  # editing these updates the rig in the scene

_applying = []  # non-empty while a preset is being applied (one rig update at the end, not one per field)


@contextmanager
def _batch():
    _applying.append(True)
    try:
        yield
    finally:
        _applying.pop()


def _update_rig(self, context):
    if _applying or self.scan_running:  # never change the rig under a running scan
        return
    from ..core.errors import InputError
    from .rig import update_rig
    try:
        update_rig(context.scene, self.preset_dict())
    except InputError as exc:  # a setting the rig cannot take: leave the rig as it was
        print(f"turntable_scanner: rig not updated: {exc}")


_PRESET_ITEMS: list = []  # Blender needs Python to keep dynamic enum strings alive


def _preset_items(self, context):
    from .user_presets import preset_choices
    _PRESET_ITEMS[:] = [(ident, label, desc) for ident, label, desc in preset_choices()]
    return _PRESET_ITEMS


def _update_preset(self, context):
    from ..core.errors import InputError
    from .user_presets import preset_path
    try:
        apply_preset(self, load_preset(preset_path(self.preset)))
    except InputError as exc:  # the settings stay as they were
        print(f"turntable_scanner: preset not loaded: {exc}")
        return
    _update_rig(self, context)


def _update_truth_display(self, context):
    from .result_import import result_objects, set_truth_display
    set_truth_display(result_objects()[1], self.truth_display)


def _update_show_legend(self, context):
    from . import overlay
    overlay.set_enabled(self.show_legend)


def _update_teach_frame(self, context):
    if _applying or not self.teach_live:
        return
    from ..core.errors import InputError
    from .teaching import show_frame
    try:
        show_frame(context.scene, self.teach_frame)
    except (InputError, FileNotFoundError) as exc:
        print(f"turntable_scanner: teaching view not updated: {exc}")


_RIG = {"update": _update_rig}


class ScannerPoseRow(bpy.types.PropertyGroup):
    """One pose of a multi-pose result's registration (report.json registration.poses), for the Results panel."""
    scan: StringProperty(name="Scan")
    status: StringProperty(name="Status")
    fitness: FloatProperty(name="Fitness")
    rmse_pct_L: FloatProperty(name="RMSE % of L")
    rotation_error_deg: FloatProperty(name="Rotation error", default=-1.0,
                                      description="Against the true pose (simulated scans; -1: unknown)")
    message: StringProperty(name="Message")


class ScannerCalibrationRow(bpy.types.PropertyGroup):
    """One score of the last calibration against its bar (core.calibration_score.judge), for the Calibrate panel."""
    name: StringProperty(name="Score")
    value: FloatProperty(name="Value")
    bar: FloatProperty(name="Bar")
    ok: BoolProperty(name="Within")


class ScannerSettings(bpy.types.PropertyGroup):
    preset: EnumProperty(name="Preset", items=_preset_items, update=_update_preset,
                         description="Load a preset (presets/ or your own saved ones) into these settings")
    # capture (Scan panel; resolution on the Rig panel's camera)
    frames: IntProperty(name="Steps per Revolution", default=_d("capture", "frames", 400), min=1, max=100000,
                        description="Frames per turn of the turntable (one laser image per step)")
    resolution_x: IntProperty(name="Width", default=_d("capture", "resolution_x", 1920), min=16, max=16384,
                              subtype="PIXEL", **_RIG)
    resolution_y: IntProperty(name="Height", default=_d("capture", "resolution_y", 1080), min=16, max=16384,
                              subtype="PIXEL", **_RIG)
    resolution_percent: IntProperty(name="Resolution %", default=_d("capture", "resolution_percent", 100),
                                    min=1, max=100, subtype="PERCENTAGE", **_RIG,
                                    description="Percentage of the width and height the frames are rendered at")
    engine: EnumProperty(name="Engine", default=_d("capture", "engine", "eevee"), **_RIG,
                         items=[("eevee", "Eevee", "Render with Eevee"),
                                ("cycles", "Cycles", "Render with Cycles on the CPU")])
    samples: IntProperty(name="Samples", default=_d("capture", "samples", 4), min=1, max=4096, **_RIG)
    laser_off: BoolProperty(name="Laser-Off Frames", default=_d("capture", "laser_off", False),
                            description="Also render a frame with the laser off at every step; it is "
                                        "subtracted before detection (ambient light, red objects)")
    poses: EnumProperty(name="Poses", default="1",
                        items=[("1", "1", "One pose"), ("2", "2", "Two poses"), ("3", "3", "Three poses"),
                               ("auto", "Auto", "As many poses (up to 3) as it takes to see what the first missed")],
                        description="Scans of the object in different resting poses, registered and merged "
                                    "(preset key capture.poses)")
    # rig
    focal_mm: FloatProperty(name="Focal Length", default=_d("rig", "focal_mm", 50.0), min=1.0, max=1000.0,
                            unit="CAMERA", **_RIG)
    sensor_mm: FloatProperty(name="Sensor Width", default=_d("rig", "sensor_mm", 36.0), min=1.0, max=100.0,
                             unit="CAMERA", **_RIG)
    camera_margin: FloatProperty(name="Distance", default=_d("rig", "margin", 1.1), min=1.0, max=5.0, **_RIG,
                                 description="Camera distance, as a multiple of the distance at which the "
                                             "object's bounding sphere just fills the frame")
    camera_elevation_deg: FloatProperty(name="Elevation", default=_d("rig", "camera_elevation_deg", 20.0),
                                        min=-30.0, max=80.0, **_RIG,
                                        description="Camera height, degrees above the object's centre")
    laser_angle_deg: FloatProperty(name="Laser Position", default=_d("rig", "laser_angle_deg", 30.0),
                                   min=5.0, max=80.0, **_RIG,
                                   description="Degrees around the turntable axis from the camera to the laser "
                                               "(the triangulation angle)")
    stripe_width_px: FloatProperty(name="Line Width", default=_d("rig", "stripe_width_px", 3.0), min=0.5,
                                   max=50.0, **_RIG, description="Width of the laser line in image pixels")
    laser_irradiance: FloatProperty(name="Power", default=_d("rig", "laser_irradiance", 6.0), min=0.01,
                                    max=1000.0, **_RIG,
                                    description="Laser irradiance on the object (sets the spot light's watts "
                                                "from its distance)")
    laser_color: FloatVectorProperty(name="Colour", subtype="COLOR", size=3, min=0.0, max=1.0,
                                     default=tuple(_d("rig", "laser_color", (1.0, 0.0, 0.0))), **_RIG,
                                     description="Laser colour (linear RGB); the detector weighs the channels by it")
    ambient: FloatProperty(name="Ambient", default=_d("rig", "ambient", 0.02), min=0.0, max=10.0, **_RIG)
    albedo: FloatProperty(name="Albedo", default=_d("rig", "albedo", 0.8), min=0.01, max=1.0, **_RIG,
                          description="Grey of the matte material given to an object that has none")
    lasers: IntProperty(name="Lasers", default=_d("rig", "lasers", 1), min=1, max=2, **_RIG,
                        description="Line lasers: 2 puts a second one on the other side of the camera (each "
                                    "frame has one laser on; a turn is scanned once per laser)")
    # realistic capture: what a real camera does to the frames (every one off by default)
    frame_format: EnumProperty(name="Frames", default=_d("capture", "frame_format", "tiff16"),
                               items=[("tiff16", "TIFF 16-bit", "16-bit linear TIFF (exact)"),
                                      ("png8", "PNG 8-bit", "8-bit sRGB PNG (quantised, lossless)"),
                                      ("jpeg", "JPEG", "8-bit sRGB JPEG of the chosen quality (a real camera's)")],
                               description="How the frames are stored (preset key capture.frame_format)")
    jpeg_quality: IntProperty(name="JPEG Quality", default=_d("capture", "jpeg_quality", 95), min=1, max=100)
    jpeg_subsampling: EnumProperty(name="Chroma", default=_d("capture", "jpeg_subsampling", "4:4:4"),
                                   items=[("4:4:4", "4:4:4", "Full-resolution colour"),
                                          ("4:2:2", "4:2:2", "Colour at half the width"),
                                          ("4:2:0", "4:2:0", "Colour at half the width and height (most cameras)")],
                                   description="JPEG chroma subsampling")
    blur_px: FloatProperty(name="Defocus Blur", default=_d("capture", "blur_px", 0.0), min=0.0, max=20.0,
                           description="Gaussian blur sigma of the optics, in pixels (0: sharp)")
    sensor_full_well_e: FloatProperty(name="Full Well", default=_d("capture", "sensor_full_well_e", 0.0), min=0.0,
                                      max=1e7, description="Electrons at full scale: shot noise std at full scale "
                                                           "is 1/sqrt(this) (7225: 3/255; 0: no shot noise)")
    sensor_read_noise_e: FloatProperty(name="Read Noise", default=_d("capture", "sensor_read_noise_e", 0.0),
                                       min=0.0, max=1e5, description="Read noise std, in electrons (needs a full well)")
    sensor_gain: FloatProperty(name="Gain", default=_d("capture", "sensor_gain", 1.0), min=0.1, max=64.0,
                               description="Analogue gain: the image is this many times brighter, and clips sooner")
    speckle_contrast: FloatProperty(name="Speckle", default=_d("capture", "speckle_contrast", 0.0), min=0.0,
                                    max=1.0, description="Laser speckle contrast: std / mean of the grain on the "
                                                         "laser light (1: fully developed)")
    speckle_grain_px: FloatProperty(name="Grain", default=_d("capture", "speckle_grain_px", 1.0), min=0.3,
                                    max=20.0, description="Speckle grain size (sigma), in pixels")
    line_width_jitter_px: FloatProperty(name="Width Variation", default=_d("capture", "line_width_jitter_px", 0.0),
                                        min=0.0, max=20.0,
                                        description="The laser line widens by a Gaussian of 0 to this sigma (px), "
                                                    "varying smoothly along it")
    effects_seed: IntProperty(name="Seed", default=_d("capture", "effects_seed", 0), min=0,
                              description="Seed of the noise and speckle (each frame's draw depends on it and the "
                                          "frame index only)")
    texture: EnumProperty(name="Texture", default=_d("capture", "texture", "none"), **_RIG,
                          items=[("none", "None", "The object's own materials, else a grey matte"),
                                 ("mesh", "Mesh Colours", "The mesh file's own vertex colours (scans of a "
                                                          "coloured PLY/OBJ); in the scene, the object's materials"),
                                 ("checker", "Checker", "A grey and brown 3-D checker on an object without "
                                                        "materials of its own")],
                          description="The object's colours (preset key capture.texture)")
    texture_period_pct: FloatProperty(name="Squares", default=_d("capture", "texture_period_pct", 10.0), min=0.5,
                                      max=100.0, **_RIG, description="Checker square size, % of the object's longest axis")
    texture_contrast: FloatProperty(name="Contrast", default=_d("capture", "texture_contrast", 0.5), min=0.0,
                                    max=1.0, **_RIG, description="Checker: the dark squares reflect (1 - this) as "
                                                                 "much red light as the light ones")
    calib_focal_pct: FloatProperty(name="Focal Error %", default=0.0, min=-20.0, max=20.0,
                                   description="scan.json's focal length is off by this many percent")
    calib_cx_px: FloatProperty(name="Principal X", default=0.0, min=-500.0, max=500.0,
                               description="scan.json's principal point is off by this many pixels in x")
    calib_cy_px: FloatProperty(name="Principal Y", default=0.0, min=-500.0, max=500.0,
                               description="scan.json's principal point is off by this many pixels in y")
    calib_laser_tilt_deg: FloatProperty(name="Laser Tilt", default=0.0, min=-10.0, max=10.0,
                                        description="scan.json's laser plane leans sideways by this many degrees")
    calib_laser_shift_mm: FloatProperty(name="Laser Shift", default=0.0, min=-100.0, max=100.0,
                                        description="scan.json's laser plane is moved this many mm along its normal")
    calib_axis_tilt_deg: FloatProperty(name="Axis Tilt", default=0.0, min=-10.0, max=10.0,
                                       description="scan.json's turntable axis leans by this many degrees")
    turntable_margin: FloatProperty(name="Turntable Diameter", default=_d("rig", "turntable_margin", 1.3),
                                    min=1.0, max=5.0, **_RIG,
                                    description="Turntable (and working volume) diameter, as a multiple of the "
                                                "object's")
    # reconstruct
    detector: EnumProperty(name="Detector", default=_d("reconstruct", "detector", "subpixel"),
                           items=[("subpixel", "Sub-pixel", "Plateau-centred centre of gravity of every run "
                                                            "above threshold (linear 0-1 threshold)"),
                                  ("report2020", "Report 2020", "The 2020 report's row maximum after a Gaussian "
                                                                "window (8-bit 0-255 threshold)")])
    threshold: FloatProperty(name="Threshold", default=_d("reconstruct", "threshold", 0.08), min=0.0, max=255.0,
                             description="Laser intensity threshold: 0-1 linear for sub-pixel, 0-255 for Report 2020")
    window: IntProperty(name="Window", default=_d("reconstruct", "window", 5), min=1, max=99,
                        description="Gaussian window length (Report 2020 detector)")
    min_width: IntProperty(name="Min Width", default=_d("reconstruct", "min_width", 1), min=1, max=1000)
    max_width: IntProperty(name="Max Width", default=_d("reconstruct", "max_width", 30), min=1, max=1000)
    two_sided: BoolProperty(name="Two-Sided Runs", default=_d("reconstruct", "two_sided", False),
                            description="Drop stripe runs whose peak is at one end (a stripe cut by a depth or "
                                        "shadow edge: its centre is biased)")
    pixel_skip: IntProperty(name="Pixel Skip", default=_d("reconstruct", "pixel_skip", 1), min=1, max=64,
                            description="Use every n-th image row")
    image_skip: IntProperty(name="Image Skip", default=_d("reconstruct", "image_skip", 1), min=1, max=64,
                            description="Use every n-th frame")
    floor_margin_pct: FloatProperty(name="Floor Margin %", default=_d("reconstruct", "floor_margin_pct", 0.5),
                                    min=0.0, max=20.0)
    outlier_k: IntProperty(name="Outlier k", default=_d("reconstruct", "outlier_k", 8), min=0, max=200,
                           description="Neighbours of the k-NN density filter (0: off)")
    outlier_std: FloatProperty(name="Outlier Std", default=_d("reconstruct", "outlier_std", 3.0), min=0.1, max=100.0)
    statistical_k: IntProperty(name="Statistical k", default=_d("reconstruct", "statistical_k", 0), min=0, max=200,
                               description="Open3D statistical outlier removal (0: off)")
    cluster_min_fraction: FloatProperty(name="Min Cluster", default=_d("reconstruct", "cluster_min_fraction", 0.0),
                                        min=0.0, max=0.5, description="Drop isolated clusters smaller than this "
                                                                      "fraction of the cloud")
    cluster_min_frames: IntProperty(name="Keep if Frames", default=_d("reconstruct", "cluster_min_frames", 0),
                                    min=0, max=100000, description="Keep a smaller cluster measured in at least "
                                                                   "this many frames (surface, not a clump; 0: off)")
    normal_k: IntProperty(name="Normal k", default=_d("reconstruct", "normal_k", 16), min=3, max=200)
    mesher: EnumProperty(name="Mesher", default=_d("reconstruct", "mesher", "poisson"),
                         items=[("poisson", "Poisson", "Open3D screened Poisson, trimmed to the measured points"),
                                ("grid", "Grid", "Range-image mesh per scan (fast)"),
                                ("ball_pivoting", "Ball Pivoting", "Open3D ball pivoting, three radii"),
                                ("alpha", "Alpha Shape", "Open3D alpha shape"),
                                ("delaunay", "Delaunay", "PyVista 3-D Delaunay (the 2020 report's; alpha 0 = hull)")])
    poisson_depth: IntProperty(name="Depth", default=_d("reconstruct", "poisson_depth", 9), min=4, max=12)
    poisson_trim: FloatProperty(name="Trim", default=_d("reconstruct", "poisson_trim", 1.5), min=0.5, max=50.0)
    alpha: FloatProperty(name="Alpha", default=_d("reconstruct", "alpha", 4.0), min=0.1, max=100.0,
                         description="Alpha shape radius, in sampling distances")
    grid_max_edge: FloatProperty(name="Max Edge", default=_d("reconstruct", "grid_max_edge", 4.0), min=0.5,
                                 max=100.0, description="Longest grid edge, in sampling distances")
    delaunay_alpha: FloatProperty(name="Alpha", default=_d("reconstruct", "delaunay_alpha", 0.0), min=0.0, max=1e9)

    output_dir: StringProperty(name="Output", subtype="DIR_PATH", default="//scan_result", **BLEND_RELATIVE_PATH,
                               description="Result directory: scan_00/ frames, cloud, mesh, report")
    # results
    last_report: StringProperty(name="Report", subtype="FILE_PATH", default="")
    forward_pct: FloatProperty(name="Forward %", default=-1.0)
    backward_pct: FloatProperty(name="Backward %", default=-1.0)
    total_pct: FloatProperty(name="Total %", default=-1.0)
    max_forward_pct_L: FloatProperty(name="Max forward % of L", default=-1.0)
    fscore_pct: FloatProperty(name="F-score 0.5 %", default=-1.0)
    registration_poses: CollectionProperty(type=ScannerPoseRow, name="Registration",
                                           description="Each pose's registration in the last multi-pose result")
    result_layout: EnumProperty(name="Layout", default="side_by_side",
                                items=[("side_by_side", "Side by Side", "The ground truth beside the reconstruction (+X)"),
                                       ("overlay", "Overlay", "The ground truth in place, over the reconstruction")],
                                description="Where the imported ground truth goes")
    truth_display: EnumProperty(name="Truth", default="SOLID", update=_update_truth_display,
                                items=[("SOLID", "Solid", "The ground truth with its heat map"),
                                       ("WIRE", "Wire", "The ground truth as a wireframe in front"),
                                       ("HIDDEN", "Hidden", "The ground truth hidden")],
                                description="How the imported ground truth is shown")
    show_legend: BoolProperty(name="Legend", default=False, update=_update_show_legend,
                              description="Draw the heat map's colour scale in the 3D views")
    # the running scan (written by the modal Scan, read by the panel)
    scan_running: BoolProperty(name="Scanning", default=False)
    scan_progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    scan_status: StringProperty(name="Status", default="")
    # calibration (Calibrate panel; addon.calibration_rig, operators/calibrate.py)
    calib_columns: IntProperty(name="Columns", default=9, min=3, max=40,
                               description="The chessboard's inner corners along a row")
    calib_rows: IntProperty(name="Rows", default=6, min=3, max=40,
                            description="The chessboard's inner corners along a column")
    calib_square: FloatProperty(name="Square Size", default=0.0, min=0.0, subtype="DISTANCE", precision=4,
                                description="Side of a square (0: sized to the object, the printed width about 1.5 "
                                            "times its bounding sphere's radius)")
    calib_views: IntProperty(name="Turntable Views", default=13, min=3, max=73,
                             description="Turntable angles of the sweep with the pattern lit")
    calib_sweep_deg: FloatProperty(name="Sweep (deg)", default=60.0, min=5.0, max=80.0,
                                   description="The sweep's angles either side of the camera")
    calib_held: BoolProperty(name="Hand-held Views", default=True,
                             description="Six views of the board held tilted in front of the camera, for the "
                                         "intrinsics")
    calib_samples: IntProperty(name="Pattern Samples", default=16, min=1, max=4096,
                               description="Render samples of the lit pattern frames (one sample aliases the "
                                           "corners; the laser frames take the Scan's samples)")
    calib_running: BoolProperty(name="Calibrating", default=False)
    calib_progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    calib_status: StringProperty(name="Status", default="")
    calibration_scores: CollectionProperty(type=ScannerCalibrationRow, name="Calibration",
                                           description="The last calibration's scores against the bars")
    calibration_file: StringProperty(name="Calibration", subtype="FILE_PATH", default="",
                                     description="calibration.json (written by Calibrate or `calibrate`)")
    use_calibration: BoolProperty(name="Use This Calibration", default=False,
                                  description="Scan reconstructs with this calibration: scan.json records the "
                                              "calibrated rig, truth.calibration the rendered one")
    live_preview: BoolProperty(name="Live Preview", default=True,
                               description="Grow the measured cloud in the viewport as frames arrive")
    # teaching view
    teach_frame: IntProperty(name="Frame", default=0, min=0, update=_update_teach_frame,
                             description="Turntable step to show stage by stage")
    teach_live: BoolProperty(name="Follow Slider", default=True,
                             description="Rebuild the teaching view when the frame slider moves")
    teach_rays: IntProperty(name="Rays", default=40, min=1, max=2000,
                            description="Camera rays drawn (evenly spread over the detected stripe points)")

    def preset_dict(self) -> dict:
        """The preset these settings make: the loaded preset with every shown setting in place."""
        from ..core.presets import with_overrides
        from .user_presets import preset_path
        base = load_preset(preset_path(self.preset)) if self.preset else _DEFAULT
        return with_overrides(base, **{key: self._value(prop) for prop, key in FIELDS.items()})

    def _value(self, prop):
        v = getattr(self, prop)
        if prop == "poses":
            return v if v == "auto" else int(v)
        if prop == "laser_color":
            return [float(f"{c:.6g}") for c in v]
        if isinstance(v, float):  # Blender stores single precision: 0.08 comes back 0.0799999982
            return float(f"{v:.6g}")
        return v


def apply_preset(settings: ScannerSettings, preset: dict) -> None:
    """Set every property from the preset; a key the preset leaves out goes back to its default."""
    with _batch():
        for prop, dotted in FIELDS.items():
            section, key = dotted.split(".", 1)
            value = preset[section].get(key)
            if value is None:
                settings.property_unset(prop)
            elif prop == "poses":
                settings.poses = str(value)
            else:
                setattr(settings, prop, value)


CLASSES = (ScannerPoseRow, ScannerCalibrationRow, ScannerSettings)


def attach():
    bpy.types.Scene.turntable_scanner = bpy.props.PointerProperty(type=ScannerSettings)


def detach():
    if hasattr(bpy.types.Scene, "turntable_scanner"):
        del bpy.types.Scene.turntable_scanner
