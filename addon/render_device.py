"""Which GPU (or software renderer) Blender draws Eevee with: recorded in report.json and bench.json."""

from __future__ import annotations


def render_device() -> str:
    """The GPU (or software renderer) Blender's OpenGL draws with, as its driver names it, e.g.
    'llvmpipe (LLVM 15.0.6, 256 bits)' for Mesa's software OpenGL or the card's name. Blender
    picks the machine's GPU by itself where one is set up (EGL): nothing to change."""
    try:
        import gpu
        return f"{gpu.platform.renderer_get()} ({gpu.platform.vendor_get()})"
    except (ImportError, SystemError, RuntimeError, AttributeError) as exc:  # no GPU context yet
        return f"unknown ({exc})"
