"""A picture of the Scanner tab without a window: background Blender cannot draw its UI, so each
registered panel's own draw() runs against a recording stand-in for UILayout, which keeps every
row, box, property, operator button, label and progress bar (with the property's real name and
current value from the scene); Pillow then draws that record in Blender's dark-theme colours.

It is a rendering of the panels' layout made from the registered panel classes, not a screenshot:
spacing, fonts and icons differ from Blender's (icons are left out).

    python -m turntable_scanner.addon.panel_picture OUT.png   (after a scan; see tools/panel_picture.py)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy


@dataclass
class Item:
    kind: str  # label, prop, operator, menu, progress, separator, row, column, box, grid
    text: str = ""
    value: str = ""
    extra: dict = field(default_factory=dict)
    children: list = field(default_factory=list)
    enabled: bool = True


class _OpProps:
    """What layout.operator() returns: operator properties may be set on it."""

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)


def _op_label(idname: str) -> str:
    """The operator's label; an operator that does not exist is an error (as in Blender's UI)."""
    mod, name = idname.split(".")
    return getattr(getattr(bpy.ops, mod), name).get_rna_type().name


_ICONS: set = set()


def _check_icon(icon: str) -> None:
    """Blender refuses unknown icon names: so does the stand-in."""
    if not _ICONS:
        fn = bpy.types.UILayout.bl_rna.functions["operator"]
        _ICONS.update(e.identifier for e in fn.parameters["icon"].enum_items)
    if icon not in _ICONS:
        raise ValueError(f"unknown icon {icon!r}")


def _prop_value(data, prop: str) -> tuple[str, str, dict]:
    rna = data.bl_rna.properties[prop]
    value = getattr(data, prop)
    # (reading `subtype` of a property with a unit makes Blender 5.0 print a warning)
    extra = {"type": rna.type, "subtype": rna.subtype if getattr(rna, "unit", "NONE") == "NONE" else "NONE"}
    if rna.type == "ENUM":
        items = [e.name for e in rna.enum_items]
        name = bpy.types.UILayout.enum_item_name(data, prop, value) or str(value)  # dynamic items too
        extra["items"] = items
        return rna.name, name, extra
    if rna.type == "BOOLEAN":
        return rna.name, "on" if value else "off", extra
    if rna.type == "FLOAT" and getattr(rna, "array_length", 0):
        extra["color"] = tuple(value)
        return rna.name, "", extra
    if rna.type == "FLOAT":
        if rna.subtype == "PERCENTAGE":
            return rna.name, f"{value:.0f} %", extra
        unit = " mm" if rna.unit == "CAMERA" else ""
        return rna.name, f"{value:.3g}{unit}", extra
    if rna.type == "INT":
        if rna.subtype == "PERCENTAGE":
            return rna.name, f"{value} %", extra
        return rna.name, f"{value}{' px' if rna.subtype == 'PIXEL' else ''}", extra
    return rna.name, str(value), extra


class RecordingLayout:
    """The parts of bpy.types.UILayout the Scanner panels use, recording instead of drawing."""

    def __init__(self, kind: str = "column", **extra):
        self.item = Item(kind, extra=extra)
        self.use_property_split = False
        self.enabled = True

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
        if name == "enabled" and "item" in self.__dict__:
            self.item.enabled = bool(value)

    def _child(self, kind, **extra):
        sub = RecordingLayout(kind, **extra)
        sub.use_property_split = self.use_property_split
        self.item.children.append(sub.item)
        return sub

    def row(self, align=False, **_):
        return self._child("row")

    def column(self, align=False, **_):
        return self._child("column")

    def box(self):
        return self._child("box")

    def grid_flow(self, columns=2, **_):
        return self._child("grid", columns=columns)

    def split(self, factor=0.5, **_):
        return self._child("row")

    def separator(self, **_):
        self.item.children.append(Item("separator"))

    def label(self, text="", icon="NONE", **_):
        _check_icon(icon)
        self.item.children.append(Item("label", text, extra={"icon": icon}))

    def prop(self, data, prop, text=None, expand=False, icon="NONE", **_):
        _check_icon(icon)
        name, value, extra = _prop_value(data, prop)
        extra.update(expand=expand, split=self.use_property_split, icon=icon)
        self.item.children.append(Item("prop", name if text is None else text, value, extra))

    def operator(self, idname, text=None, icon="NONE", depress=False, **_):
        _check_icon(icon)
        self.item.children.append(Item("operator", _op_label(idname) if text is None else text,
                                       extra={"icon": icon, "depress": depress, "idname": idname}))
        return _OpProps()

    def menu(self, menu, text=None, icon="NONE", **_):
        _check_icon(icon)
        self.item.children.append(Item("menu", getattr(bpy.types, menu).bl_label if text is None else text,
                                       extra={"icon": icon}))

    def progress(self, factor=0.0, type="BAR", text=""):
        self.item.children.append(Item("progress", text, extra={"factor": float(factor)}))


def _flatten(item):
    yield item
    for c in item.children:
        yield from _flatten(c)


def record_panels(context):
    """[(panel class, flat list of recorded items)] for every Scanner panel, in registration order."""
    from .panels import CLASSES
    out = []
    for cls in CLASSES:
        lay = RecordingLayout()
        stand_in = type("PanelStandIn", (), {"layout": lay})()
        cls.draw(stand_in, context)
        out.append((cls, list(_flatten(lay.item))[1:]))
        cls._recorded = lay.item
    return out


# ------------------------------------------------------------------ drawing (Pillow)

BG, PANEL, HEADER, WIDGET, WIDGET_HI, BOX = (40, 40, 40), (48, 48, 48), (61, 61, 61), (84, 84, 84), (71, 114, 179), (42, 42, 42)
GLYPHS = {"TRIA_LEFT": "◀", "TRIA_RIGHT": "▶", "ADD": "+", "PRESET": "☰"}  # icon-only buttons
TEXT, TEXT_DIM, ROW = (230, 230, 230), (160, 160, 160), 24


class _Painter:
    def __init__(self, draw, font, small):
        self.d, self.font, self.small = draw, font, small

    def text(self, x, y, s, fill=TEXT, anchor="lm", font=None):
        self.d.text((x, y), s, fill=fill, font=font or self.font, anchor=anchor)

    def fit(self, s, width):
        while s and self.d.textlength(s, font=self.font) > width - 8:
            s = s[:-2] + "…" if len(s) > 2 else s[:-1]
        return s

    def height(self, item) -> int:
        k = item.kind
        if k in ("row",):
            return max([self.height(c) for c in item.children] or [0])
        if k == "grid":
            n = item.extra["columns"]
            rows = [item.children[i:i + n] for i in range(0, len(item.children), n)]
            return sum(max(self.height(c) for c in r) for r in rows)
        if k in ("column", "box"):
            pad = 12 if k == "box" else 0
            return sum(self.height(c) for c in item.children) + pad
        if k == "separator":
            return 8
        if k == "prop" and item.extra.get("expand"):
            return ROW
        return ROW

    def draw(self, item, x, y, w) -> int:
        k = item.kind
        dim = not item.enabled
        if k in ("column", "box"):
            if k == "box":
                h = self.height(item)
                self.d.rounded_rectangle([x, y + 2, x + w, y + h - 2], 4, fill=BOX, outline=(30, 30, 30))
                x, y, w = x + 6, y + 6, w - 12
            for c in item.children:
                c.enabled = c.enabled and item.enabled
                y += self.draw(c, x, y, w)
            return self.height(item) if k == "column" else self.height(item)
        if k == "row":
            n = max(1, len(item.children))
            small = [c for c in item.children if c.kind in ("operator", "menu") and not c.text]
            icon_w = 26
            rest = (w - icon_w * len(small)) / max(1, n - len(small))
            cx = x
            for c in item.children:
                c.enabled = c.enabled and item.enabled
                cw = icon_w if c in small else rest
                self.draw(c, cx, y, cw - 2)
                cx += cw
            return self.height(item)
        if k == "grid":
            n = item.extra["columns"]
            for i, c in enumerate(item.children):
                self.draw(c, x + (i % n) * w / n, y + (i // n) * ROW, w / n)
            return self.height(item)
        if k == "separator":
            return 8
        mid = y + ROW / 2
        fg = TEXT_DIM if dim else TEXT
        if k == "label":
            self.text(x + 4, mid, self.fit(item.text, w), fill=fg)
        elif k in ("operator", "menu"):
            fill = WIDGET_HI if item.extra.get("depress") else WIDGET
            self.d.rounded_rectangle([x, y + 2, x + w, y + ROW - 2], 4, fill=fill)
            label = item.text or GLYPHS.get(item.extra.get("icon"), "•")
            if k == "menu" and item.text:
                label += "  ▾"
            self.text(x + w / 2, mid, self.fit(label, w), fill=fg, anchor="mm")
        elif k == "progress":
            f = item.extra["factor"]
            self.d.rounded_rectangle([x, y + 3, x + w, y + ROW - 3], 4, fill=WIDGET)
            if f > 0:
                self.d.rounded_rectangle([x, y + 3, x + max(8, w * f), y + ROW - 3], 4, fill=WIDGET_HI)
            self.text(x + w / 2, mid, self.fit(item.text, w), anchor="mm")
        elif k == "prop":
            self._prop(item, x, y, w, fg)
        return ROW

    def _prop(self, item, x, y, w, fg):
        mid = y + ROW / 2
        e = item.extra
        if e.get("expand") and e.get("items"):
            n = len(e["items"])
            for i, name in enumerate(e["items"]):
                on = name == item.value
                self.d.rounded_rectangle([x + i * w / n, y + 2, x + (i + 1) * w / n - 2, y + ROW - 2], 3,
                                         fill=WIDGET_HI if on else WIDGET)
                self.text(x + (i + 0.5) * w / n, mid, self.fit(name, w / n), fill=fg, anchor="mm")
            return
        if e["type"] == "BOOLEAN":
            self.d.rounded_rectangle([x + 4, mid - 7, x + 18, mid + 7], 3, fill=WIDGET_HI if item.value == "on" else WIDGET)
            if item.value == "on":
                self.text(x + 11, mid, "✓", anchor="mm")
            self.text(x + 26, mid, self.fit(item.text, w - 26), fill=fg)
            return
        split = e.get("split") and item.text
        if split:
            self.text(x + w * 0.42, mid, self.fit(item.text, w * 0.42), fill=TEXT_DIM, anchor="rm")
            x, w = x + w * 0.45, w * 0.55
        if "color" in e:
            rgb = tuple(int(255 * min(1.0, max(0.0, c)) ** (1 / 2.2)) for c in e["color"])
            self.d.rounded_rectangle([x, y + 2, x + w, y + ROW - 2], 4, fill=rgb)
            return
        self.d.rounded_rectangle([x, y + 2, x + w, y + ROW - 2], 4, fill=WIDGET)
        if e["type"] in ("ENUM",):
            self.text(x + 6, mid, self.fit(item.value + "  ▾", w), fill=fg)
        elif e["type"] == "STRING":
            shown = item.value if len(item.value) < 34 else "…" + item.value[-32:]
            self.text(x + 6, mid, self.fit((f"{item.text}: " if not split else "") + shown, w), fill=fg)
        else:
            if split:
                self.text(x + w / 2, mid, self.fit(item.value, w), fill=fg, anchor="mm")
            else:
                self.text(x + 6, mid, self.fit(item.text, w / 2), fill=fg)
                self.text(x + w - 6, mid, item.value, fill=fg, anchor="rm")


def render_panel_picture(context, path, width: int = 380) -> str:
    """Draw the recorded Scanner panels (every one open) into a PNG at `path`."""
    from PIL import Image, ImageDraw, ImageFont
    import matplotlib
    fonts = matplotlib.get_data_path() + "/fonts/ttf/"
    font = ImageFont.truetype(fonts + "DejaVuSans.ttf", 12)
    bold = ImageFont.truetype(fonts + "DejaVuSans-Bold.ttf", 12)
    small = ImageFont.truetype(fonts + "DejaVuSans.ttf", 10)
    panels = record_panels(context)
    probe = _Painter(ImageDraw.Draw(Image.new("RGB", (1, 1))), font, small)
    heights = [probe.height(cls._recorded) + 30 + 8 for cls, _ in panels]
    H = sum(heights) + 60
    img = Image.new("RGB", (width, H), BG)
    d = ImageDraw.Draw(img)
    p = _Painter(d, font, small)
    d.rectangle([0, 0, width, 26], fill=(35, 35, 35))
    p.text(10, 13, "3D View sidebar  >  Scanner", fill=TEXT_DIM)
    y = 32
    for (cls, _), h in zip(panels, heights):
        child = bool(getattr(cls, "bl_parent_id", ""))
        x0 = 14 if child else 6
        d.rounded_rectangle([x0, y, width - 6, y + h - 6], 5, fill=PANEL)
        d.rounded_rectangle([x0, y, width - 6, y + 24], 5, fill=HEADER)
        p.text(x0 + 10, y + 12, "▾  " + cls.bl_label, font=bold)
        p.draw(cls._recorded, x0 + 8, y + 30, width - x0 - 22)
        y += h
    p.text(width / 2, H - 16, "Layout drawn from the registered panel classes' draw()", fill=TEXT_DIM,
           anchor="mm", font=small)
    img.save(path)
    return str(path)
