"""Whether a panel's labels fit, read from the layout's text widths (in the application).

A panel's draw() runs against a stand-in layout that records the tree of rows, columns,
splits and items it makes; widths are then given out as Blender gives them (a column passes
its width down, a row shares it among its items, an icon-only button takes one UI unit, a
property split gives its label 40%), and every text is measured with Blender's own font at the
UI's scale (blf). A text wider than the room its item leaves it is what Blender cuts with
"..." on screen. Approximate (Blender's exact paddings are not public), so the margins are
generous: a label that fails here is cut for certain."""
import bpy
import blf

SPLIT_LABEL = 0.4          # Blender's property split: the label's share of the row
PADDING_UNITS = 1.0        # text padding inside a button, in UI units (both sides together)


def unit() -> float:
    return 20.0 * bpy.context.preferences.system.ui_scale


def text_width(text: str) -> float:
    style = bpy.context.preferences.ui_styles[0].widget
    blf.size(0, style.points * bpy.context.preferences.system.ui_scale)
    return blf.dimensions(0, text)[0]


class Node:
    def __init__(self, kind, parent=None, factor=None, split=False):
        self.kind, self.children, self.factor = kind, [], factor
        self.use_property_split = split if parent is None else parent.use_property_split
        self.use_property_decorate = False
        self.alert = self.enabled = self.active = True
        self.scale_x = self.scale_y = 1.0
        self.alignment = "EXPAND"
        if parent is not None:
            parent.children.append(self)

    # containers
    def row(self, align=False, heading="", **_):
        return Node("row", self)

    def column(self, align=False, heading="", **_):
        return Node("column", self)

    def box(self):
        return Node("box", self)

    def split(self, factor=0.5, align=False):
        return Node("split", self, factor=factor)

    def grid_flow(self, **_):
        return Node("column", self)

    # items
    def _item(self, texts, icon_only=False, fixed_units=0.0):
        leaf = Node("item", self)
        leaf.texts, leaf.icon_only, leaf.fixed_units = texts, icon_only, fixed_units
        return leaf

    def label(self, text="", icon="NONE", **_):
        self._item([text] if text else [], icon_only=not text, fixed_units=1.0 if icon != "NONE" else 0.0)

    def operator(self, idname, text=None, icon="NONE", **_):
        if text is None:
            op = getattr(bpy.types, _op_class(idname), None)
            text = getattr(op, "bl_label", idname) if op else idname
        self._item([text] if text else [], icon_only=not text, fixed_units=1.0 if icon != "NONE" else 0.0)
        return _Props()

    def menu(self, menu, text=None, icon="NONE", **_):
        self._item([text or ""], fixed_units=1.0)

    def prop(self, data, prop, text=None, icon="NONE", slider=False, toggle=False, expand=False, **_):
        props = data.bl_rna.properties
        rna = props[prop] if prop in props else data.properties.bl_rna.properties[prop]   # an operator
        name = rna.name if text is None else text
        value = getattr(data, prop)
        shown = ""
        if rna.type == "ENUM" and not getattr(rna, "is_enum_flag", False):
            shown = next((i.name for i in rna.enum_items if i.identifier == value), str(value))
        elif rna.type == "STRING":
            shown = ""
        elif rna.type in ("FLOAT", "INT") and not getattr(rna, "is_array", False):
            shown = "-0000.00"
        if rna.type == "BOOLEAN" and not toggle and icon == "NONE":
            self._item([name] if name else [], fixed_units=1.0)          # a checkbox and its text
        elif getattr(rna, "is_array", False) and rna.type == "FLOAT":
            col = self.column()
            if name:
                col._item([name])
            for axis in "XYZW"[:rna.array_length]:
                col._item([f"{axis} -0.000"])
        elif self.use_property_split and name:
            split = self.split(factor=SPLIT_LABEL)
            split._item([name])
            split._item([shown] if shown else [], icon_only=not shown)
        else:
            together = f"{name} {shown}".strip() if rna.type != "ENUM" else shown or name
            self._item([together] if together else [], icon_only=not together,
                       fixed_units=1.0 if rna.type == "ENUM" else 0.0)

    def prop_search(self, *a, **k):
        self._item(["search"])

    def template_list(self, *a, **k):
        self._item([], icon_only=True)

    def template_icon(self, *a, **k):
        self._item([], icon_only=True)

    def separator(self, *a, **k):
        pass

    def context_pointer_set(self, *a, **k):
        pass


class _Props:
    """What operator() returns: its properties, set by the panel (not needed here)."""
    def __setattr__(self, name, value):
        pass


def _op_class(idname: str) -> str:
    mod, name = idname.split(".")
    return f"{mod.upper()}_OT_{name}"


def cut_texts(root: Node, width: float) -> list:
    """(text, needed px, room px) for every text the layout would cut at `width`."""
    out = []
    _give(root, width, out)
    return out


def _give(node: Node, width: float, out: list):
    if node.kind == "item":
        room = width - node.fixed_units * unit() - PADDING_UNITS * unit()
        for text in node.texts:
            need = text_width(text)
            if need > room:
                out.append((text, round(need), round(room)))
        return
    kids = node.children
    if not kids:
        return
    if node.kind == "row":
        fixed = [k for k in kids if k.kind == "item" and k.icon_only]
        share = (width - unit() * len(fixed)) / max(1, len(kids) - len(fixed))
        for k in kids:
            _give(k, unit() if k in fixed else share, out)
    elif node.kind == "split":
        f = node.factor or 0.5
        _give(kids[0], width * f, out)
        for k in kids[1:]:
            _give(k, width * (1 - f) / max(1, len(kids) - 1), out)
    else:
        inner = width - (0.5 * unit() if node.kind == "box" else 0.0)
        for k in kids:
            _give(k, inner, out)


def panel_layout(panel_cls, context, width_split=False) -> Node:
    """The layout a panel's draw (and draw_header, if any) makes, recorded."""
    root = Node("column", split=width_split)
    holder = type("Panel", (), {"layout": root})()
    if hasattr(panel_cls, "draw_header"):
        panel_cls.draw_header(holder, context)
    panel_cls.draw(holder, context)
    return root
