"""Turntable Scanner core: the scanner's science, free of bpy.

Everything here runs in plain Python (numpy, scipy, scikit-image, open3d) so the same
reconstruction serves Blender, the console command and data from real hardware.
"""
