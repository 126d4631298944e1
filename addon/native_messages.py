"""Blender's own start-up messages out of the command line's terminal (core.native_stderr).

Headless Blender makes its OpenGL context at the first Eevee render of a process and prints three
`EGL Error (0x3009): EGL_BAD_MATCH` lines on the way, whatever the scan. `quiet_first_eevee_render()`
(the command line holds it around every command) catches file descriptor 2 from that render's
render_init to its render_post into the debug log and passes every other line through when the
render ends: the terminal of a successful run shows no error line, and a real error still shows.
Later renders (the context exists) are not touched; `--debug` leaves everything alone.
"""

from __future__ import annotations

from contextlib import contextmanager

import bpy
from bpy.app.handlers import persistent

from ..core.native_stderr import Window

_window = Window("the first Eevee render of the process (Blender makes its OpenGL context)")
_state = {"context_made": False}


def _is_eevee(scene) -> bool:
    try:
        return "EEVEE" in scene.render.engine
    except AttributeError:
        return False


@persistent
def _on_render_init(scene, *_):
    if not _state["context_made"] and _is_eevee(scene):
        _window.open()


@persistent
def _on_render_end(scene, *_):
    if _window.is_open:
        _window.close()
        _state["context_made"] = True


HANDLERS = (("render_init", _on_render_init), ("render_post", _on_render_end), ("render_cancel", _on_render_end))


@contextmanager
def quiet_first_eevee_render(enabled: bool = True):
    """Within: the first Eevee render's stderr goes through core.native_stderr.Window."""
    if not enabled:
        yield
        return
    added = []
    for name, fn in HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)
            added.append((lst, fn))
    try:
        yield
    finally:
        _window.close()  # a render that raised: what it printed, known noise aside, shows now
        for lst, fn in added:
            if fn in lst:
                lst.remove(fn)
