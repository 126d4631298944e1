"""docs/scanner_panel.png: the Scanner tab's panels as they stand after a small scan of Suzanne.

Background Blender cannot draw its UI, so this registers the extension, scans Suzanne through the
Scan operator (quick preset, 24 frames at 10 % of 1920x1080, Cycles, to keep it short), loads the
result numbers into the Results panel, and draws the registered panels' own draw() through a
recording stand-in layout (addon/panel_picture.py), rasterised with Pillow.

    .venv/bin/python tools/panel_picture.py [OUT.png] [WORK_DIR]
"""

import sys
import tempfile
from pathlib import Path

import bpy

import turntable_scanner as extension
from turntable_scanner.addon.capture import reset_scene
from turntable_scanner.addon.panel_picture import render_panel_picture
from turntable_scanner.addon.rig import mesh_object_from_file


def main(argv):
    out = Path(argv[0]) if argv else Path(__file__).resolve().parents[1] / "docs/scanner_panel.png"
    work = Path(argv[1]) if len(argv) > 1 else Path(tempfile.mkdtemp()) / "scan"
    extension.register()
    reset_scene()
    ob = mesh_object_from_file("suzanne")
    bpy.context.view_layer.objects.active = ob
    s = bpy.context.scene.turntable_scanner
    s.preset, s.frames, s.resolution_percent, s.engine = "quick", 24, 10, "cycles"
    s.output_dir = str(work)
    bpy.ops.scanner.scan()
    print(render_panel_picture(bpy.context, out))


if __name__ == "__main__":
    main(sys.argv[1:])
