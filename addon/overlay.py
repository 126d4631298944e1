"""The heat map's colour scale, drawn over every 3D view (a POST_PIXEL draw handler, gpu + blf).

The legend shows the fixed ramp of result_import (0 = blue .. 2 % of L = red, above is red too)
with ticks labelled in % of L and in millimetres, for the result imported last (read from the
"Turntable Scanner Result" collection). GPU shaders are made lazily inside the draw callback,
never at import: in background mode (`bpy.app.background`) there is no GPU context, shader
creation raises, and the callback returns before touching gpu or blf.

`set_enabled(True/False)` adds/removes the handler (scene property `show_legend` and the operator
`scanner.toggle_legend` call it); registration.unregister() removes it.
"""

from __future__ import annotations

import bpy

from . import result_import as ri

_handle = None
_shaders: dict = {}
_failed = False  # a drawing error is printed once, not every redraw

TICKS_PCT = (0.0, 0.5, 1.0, 1.5, 2.0)
LABELLED_PCT = (0.0, 1.0, 2.0)


def is_enabled() -> bool:
    return _handle is not None


def _tag_redraw():
    wm = getattr(bpy.context, "window_manager", None)
    for win in getattr(wm, "windows", ()):
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def set_enabled(on: bool) -> bool:
    """Add (on) or remove the draw handler; returns whether it is on now. Idempotent."""
    global _handle, _failed
    if on and _handle is None:
        _failed = False
        _handle = bpy.types.SpaceView3D.draw_handler_add(draw_callback, (), "WINDOW", "POST_PIXEL")
    elif not on and _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    _tag_redraw()
    return _handle is not None


def toggle() -> bool:
    return set_enabled(not is_enabled())


def disable() -> None:
    set_enabled(False)
    _shaders.clear()


def tick_labels(info: dict) -> list[tuple[float, str, str]]:
    """(position 0..1 on the bar, '% of L' text, mm text) of the labelled ticks."""
    L = float(info["longest_axis"])
    top = float(info.get("ramp_top_pct", ri.RAMP_TOP_PCT))
    units = str(info.get("units", "m"))
    out = []
    for pct in LABELLED_PCT:
        value = pct / 100.0 * L
        mm = ri.to_mm(value, units)
        length = f"{mm:.3g} mm" if mm is not None else f"{value:.3g} {units}"
        pct_text = "0" if pct == 0 else f"{pct:g} % L"
        out.append((pct / top, pct_text, "0" if pct == 0 else length))
    return out


def legend_layout(info: dict, ui_scale: float = 1.0, origin=(20.0, 30.0)) -> dict:
    """Geometry of the legend in region pixels (pure: no gpu), for the draw callback and tests."""
    s = ui_scale
    x0, y0 = origin[0] * s, origin[1] * s + 34 * s
    w, h = 240 * s, 14 * s
    top = float(info.get("ramp_top_pct", ri.RAMP_TOP_PCT))
    bar = []  # (x, y, rgba) quads between ramp stops, smooth colours
    for (p0, c0), (p1, c1) in zip(ri.RAMP[:-1], ri.RAMP[1:]):
        xa, xb = x0 + p0 * w, x0 + p1 * w
        bar.append(((xa, y0), (xb, y0), (xb, y0 + h), (xa, y0 + h), (*c0, 1.0), (*c1, 1.0), (*c1, 1.0), (*c0, 1.0)))
    ticks = [x0 + pct / top * w for pct in TICKS_PCT]
    labels = [(x0 + t * w, y0 - 6 * s, pct_text, mm_text) for t, pct_text, mm_text in tick_labels(info)]
    title = "Scan error (vertex to other surface)"
    return {"x0": x0, "y0": y0, "w": w, "h": h, "bar": bar, "ticks": ticks, "labels": labels,
            "title": title, "title_pos": (x0, y0 + h + 8 * s), "scale": s,
            "box": (x0 - 10 * s, y0 - 40 * s, w + 40 * s, h + 70 * s)}


def _shader(name: str):
    import gpu
    if name not in _shaders:
        _shaders[name] = gpu.shader.from_builtin(name)
    return _shaders[name]


def _rect_tris(x, y, w, h):
    return [(x, y), (x + w, y), (x + w, y + h), (x, y), (x + w, y + h), (x, y + h)]


def _draw(lay: dict) -> None:
    import blf
    import gpu
    from gpu_extras.batch import batch_for_shader

    s = lay["scale"]
    gpu.state.blend_set("ALPHA")
    flat = _shader("UNIFORM_COLOR")
    bx, by, bw, bh = lay["box"]
    flat.bind()
    flat.uniform_float("color", (0.0, 0.0, 0.0, 0.55))
    batch_for_shader(flat, "TRIS", {"pos": _rect_tris(bx, by, bw, bh)}).draw(flat)

    smooth = _shader("SMOOTH_COLOR")
    pos, col = [], []
    for a, b, c, d, ca, cb, cc, cd in lay["bar"]:
        pos += [a, b, c, a, c, d]
        col += [ca, cb, cc, ca, cc, cd]
    batch_for_shader(smooth, "TRIS", {"pos": pos, "color": col}).draw(smooth)

    tick_pos = []
    for x in lay["ticks"]:
        tick_pos += _rect_tris(x - 0.75 * s, lay["y0"] - 4 * s, 1.5 * s, lay["h"] + 4 * s)
    flat.bind()
    flat.uniform_float("color", (1.0, 1.0, 1.0, 0.9))
    batch_for_shader(flat, "TRIS", {"pos": tick_pos}).draw(flat)
    gpu.state.blend_set("NONE")

    font = 0
    blf.color(font, 1.0, 1.0, 1.0, 1.0)
    blf.size(font, 11 * s)
    tx, ty = lay["title_pos"]
    blf.position(font, tx, ty, 0)
    blf.draw(font, lay["title"])
    for x, y, pct_text, mm_text in lay["labels"]:
        for k, text in enumerate((pct_text, mm_text)):
            tw, th = blf.dimensions(font, text)
            blf.position(font, x - tw / 2, y - (k + 1) * 13 * s, 0)
            blf.draw(font, text)


def draw_callback() -> None:
    """POST_PIXEL callback. Does nothing in background mode or when no result is imported."""
    global _failed
    if bpy.app.background or _failed:
        return
    info = ri.result_info()
    if info is None:
        return
    try:
        scale = bpy.context.preferences.system.ui_scale
        _draw(legend_layout(info, scale))
    except Exception as exc:  # a broken overlay must not break the viewport every redraw
        _failed = True
        print(f"Turntable Scanner: legend not drawn: {exc}")
