"""The Blender side of Turntable Scanner: everything that touches bpy."""
