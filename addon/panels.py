"""The Scanner tab in the 3D view sidebar."""

from __future__ import annotations

import bpy


class VIEW3D_PT_turntable_scanner(bpy.types.Panel):
    bl_label = "Turntable Scanner"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Scanner"

    def draw(self, context):
        s = context.scene.turntable_scanner
        col = self.layout.column()
        col.prop(s, "preset")
        col.prop(s, "frames")
        col.prop(s, "resolution_percent")
        col.prop(s, "engine")
        col.prop(s, "output_dir")
        col.operator("scanner.create_rig", icon="CAMERA_DATA")
        row = col.row(align=True)
        row.operator("scanner.scan", icon="RENDER_ANIMATION")
        row.operator("scanner.scan", text="Resume", icon="FILE_REFRESH").resume = True
        if s.forward_pct >= 0:
            box = col.box()
            box.label(text=f"Forward {s.forward_pct:.2f} %")
            box.label(text=f"Backward {s.backward_pct:.2f} %")
            box.label(text=f"Total {s.total_pct:.2f} %")
            box.label(text=s.last_report)
        res = col.box()
        res.label(text="Results", icon="MOD_MASK")
        res.prop(s, "result_layout", text="")
        op = res.operator("scanner.import_result", icon="IMPORT")
        op.layout = s.result_layout
        row = res.row(align=True)
        row.prop(s, "truth_display", expand=True)
        row = res.row(align=True)
        row.operator("scanner.toggle_truth", icon="HIDE_OFF")
        row.operator("scanner.toggle_legend", icon="COLOR", depress=s.show_legend)
        res.operator("scanner.open_report", icon="URL")


CLASSES = (VIEW3D_PT_turntable_scanner,)
