"""Thin operators: gather settings, call one function of addon/, report. CLASSES: every operator,
in registration order (the root __init__ registers them)."""


def __getattr__(name):
    if name == "CLASSES":  # imported on request: the operator modules import bpy
        from . import calibrate, presets, results, scan, teaching
        return (*scan.CLASSES, *calibrate.CLASSES, *presets.CLASSES, *teaching.CLASSES, *results.CLASSES)
    raise AttributeError(name)
