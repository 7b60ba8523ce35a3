"""Node groups implementing SPEC.md sections 2-5 with shader math nodes.

Each group carries a version in a custom property; ``ensure_group`` builds it once
and rebuilds it in place when the stored version is older, so building twice leaves
one copy and materials that use it keep working.
"""
import bpy

from ..addon.core.modality import IMAGES
from ..addon.core.transfer import ALPHA_CLAMP, LUTS, MAX_LH_REGIONS, WIDTH_EPS

PREFIX = "PETCT "
FUSED = tuple(m.label for m in IMAGES)   # the Fusion group's inputs: "CT", "PET", "MR"


def _socket(ng, name, in_out, kind="NodeSocketFloat", default=None):
    s = ng.interface.new_socket(name=name, in_out=in_out, socket_type=kind)
    if default is not None and hasattr(s, "default_value"):
        s.default_value = default
    return s


def _math(ng, op, a=None, b=None, c=None, clamp=False, x=0):
    n = ng.nodes.new("ShaderNodeMath")
    n.operation = op
    n.use_clamp = clamp
    n.location = (x, 0)
    for i, v in enumerate((a, b, c)):
        if v is None:
            continue
        if isinstance(v, (int, float)):
            n.inputs[i].default_value = float(v)
        else:
            ng.links.new(v, n.inputs[i])
    return n.outputs[0]


def _vmath(ng, op, a, b=None, scale=None):
    n = ng.nodes.new("ShaderNodeVectorMath")
    n.operation = op
    ng.links.new(a, n.inputs[0])
    if b is not None:
        ng.links.new(b, n.inputs[1])
    if scale is not None:
        ng.links.new(scale, n.inputs["Scale"])
    return n.outputs[0]


def _io(ng):
    gi = ng.nodes.new("NodeGroupInput")
    go = ng.nodes.new("NodeGroupOutput")
    gi.location, go.location = (-800, 0), (800, 0)
    return gi.outputs, go.inputs


def _build_spike(ng):
    """alpha = a_min + (a_max - a_min) * min(clamp(1 + d/wl), clamp(1 - d/wr)), d = x - c;
    zero opacity for values below Empty Below (empty space, SPEC 1 and grid.py). Each side is
    one multiply-add by the reciprocal width: the widths are driven constants, so Cycles folds
    the reciprocals and every shader evaluation runs 8 math nodes."""
    for name, default in (("Value", 0.0), ("Centre", 0.0), ("Left Width", 1.0), ("Right Width", 1.0),
                          ("Alpha Min", 0.0), ("Alpha Max", 1.0), ("Empty Below", -1e30)):
        _socket(ng, name, "INPUT", default=default)
    _socket(ng, "Alpha", "OUTPUT")
    i, o = _io(ng)
    d = _math(ng, "SUBTRACT", i["Value"], i["Centre"])
    # A zero width is the limit w -> 0+: the WIDTH_EPS floor makes the edge a step.
    per_left = _math(ng, "DIVIDE", 1.0, _math(ng, "MAXIMUM", i["Left Width"], WIDTH_EPS))
    per_right = _math(ng, "DIVIDE", -1.0, _math(ng, "MAXIMUM", i["Right Width"], WIDTH_EPS))
    left = _math(ng, "MULTIPLY_ADD", d, per_left, 1.0, clamp=True)
    right = _math(ng, "MULTIPLY_ADD", d, per_right, 1.0, clamp=True)
    s = _math(ng, "MINIMUM", left, right)
    span = _math(ng, "SUBTRACT", i["Alpha Max"], i["Alpha Min"])
    alpha = _math(ng, "MULTIPLY_ADD", s, span, i["Alpha Min"], clamp=True)
    keep = _math(ng, "SUBTRACT", 1.0, _math(ng, "LESS_THAN", i["Value"], i["Empty Below"]))
    ng.links.new(_math(ng, "MULTIPLY", alpha, keep), o["Alpha"])


def _build_lut(ng, lut):
    _socket(ng, "Value", "INPUT", default=0.0)
    _socket(ng, "Low", "INPUT", default=0.0)
    _socket(ng, "High", "INPUT", default=1.0)
    _socket(ng, "Colour", "OUTPUT", kind="NodeSocketColor")
    i, o = _io(ng)
    mr = ng.nodes.new("ShaderNodeMapRange")
    mr.clamp = True
    ng.links.new(i["Value"], mr.inputs["Value"])
    ng.links.new(i["Low"], mr.inputs["From Min"])
    ng.links.new(i["High"], mr.inputs["From Max"])
    ramp = ng.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.interpolation = "LINEAR"
    ramp.color_ramp.color_mode = "RGB"
    els = ramp.color_ramp.elements
    points = LUTS[lut]
    while len(els) < len(points):
        els.new(0.5)
    for el, (pos, rgb) in zip(els, points):
        el.position = pos
        el.color = (*rgb, 1.0)
    ng.links.new(mr.outputs["Result"], ramp.inputs["Fac"])
    ng.links.new(ramp.outputs["Color"], o["Colour"])


def _box_excess(ng, offset_from_centre, half=None):
    """max over the axes of |offset| (less half, a vector, if given): a box test in a few
    nodes, however the box was found."""
    magnitude = _vmath(ng, "ABSOLUTE", offset_from_centre)
    excess = ng.nodes.new("ShaderNodeSeparateXYZ")
    ng.links.new(magnitude if half is None else _vmath(ng, "SUBTRACT", magnitude, half), excess.inputs[0])
    return _math(ng, "MAXIMUM", _math(ng, "MAXIMUM", excess.outputs[0], excess.outputs[1]), excess.outputs[2])


def _build_in_grid(ng):
    """1 where the object-space position lies within the grid's extent (EXTENT_PAD_VOXELS
    around its voxel centres, as the reference has it), else 0. EEVEE clamps a grid at its
    edge; without this mask it would show the edge value everywhere the other modality's grid
    reaches beyond (PET partly outside the CT). The inputs (reference.extent_unit_box) make the extent a
    unit box about its centre: each row maps the position, less the extent's centre, to that
    axis's offset in half-extents, so inside is max |u| < 1 (strict, as the reference's
    extent test)."""
    _socket(ng, "Position", "INPUT", kind="NodeSocketVector")
    for name in ("Centre", "Row I", "Row J", "Row K"):
        _socket(ng, name, "INPUT", kind="NodeSocketVector")
    _socket(ng, "Limit", "INPUT", default=1.0)
    _socket(ng, "Mask", "OUTPUT")
    i, o = _io(ng)
    local = _vmath(ng, "SUBTRACT", i["Position"], i["Centre"])
    u = ng.nodes.new("ShaderNodeCombineXYZ")
    for axis, row in enumerate(("Row I", "Row J", "Row K")):
        ng.links.new(_vmath_value(ng, "DOT_PRODUCT", local, i[row]), u.inputs[axis])
    ng.links.new(_math(ng, "LESS_THAN", _box_excess(ng, u.outputs[0]), i["Limit"]), o["Mask"])


def _build_clip(ng):
    """core/clipping.py in object space: 1 where the position is inside the kept box
    (Study Lo + Study Size x [min(Clip Min, Clip Max), max(...)]) and, with Use Plane,
    behind the plane n . p <= n . centre + Plane Offset x half the box along n; else 0.
    Edges are kept. A zero normal is no plane, as in the core. The box is tested as
    max |p - its centre| - its half size <= 0: the sockets are driven constants, so Cycles
    folds everything but eight nodes on the position, and the plane's nodes fold away while
    Use Plane is off."""
    _socket(ng, "Position", "INPUT", kind="NodeSocketVector")
    for name in ("Study Lo", "Study Size", "Clip Min", "Clip Max", "Plane Normal"):
        _socket(ng, name, "INPUT", kind="NodeSocketVector")
    _socket(ng, "Use Plane", "INPUT", default=0.0)
    _socket(ng, "Plane Offset", "INPUT", default=0.0)
    _socket(ng, "Keep", "OUTPUT")
    i, o = _io(ng)
    size = i["Study Size"]
    lo_f = _vmath(ng, "MINIMUM", i["Clip Min"], i["Clip Max"])
    hi_f = _vmath(ng, "MAXIMUM", i["Clip Min"], i["Clip Max"])
    half_scale = _math(ng, "ADD", 0.5, 0.0)
    mid_f = _vmath(ng, "SCALE", _vmath(ng, "ADD", lo_f, hi_f), scale=half_scale)
    half_f = _vmath(ng, "SCALE", _vmath(ng, "SUBTRACT", hi_f, lo_f), scale=half_scale)
    box_centre = _vmath(ng, "ADD", i["Study Lo"], _vmath(ng, "MULTIPLY", size, mid_f))
    offset = _vmath(ng, "SUBTRACT", i["Position"], box_centre)
    outside = _math(ng, "GREATER_THAN", _box_excess(ng, offset, _vmath(ng, "MULTIPLY", size, half_f)), 0.0)
    keep = _math(ng, "SUBTRACT", 1.0, outside)
    n = _vmath(ng, "NORMALIZE", i["Plane Normal"])
    centre = _vmath(ng, "ADD", i["Study Lo"], _vmath(ng, "SCALE", size, scale=half_scale))
    half = _math(ng, "MULTIPLY", _vmath_value(ng, "DOT_PRODUCT", _vmath(ng, "ABSOLUTE", size),
                                               _vmath(ng, "ABSOLUTE", n)), 0.5)
    dist = _math(ng, "MULTIPLY_ADD", i["Plane Offset"], half, _vmath_value(ng, "DOT_PRODUCT", n, centre))
    beyond = _math(ng, "GREATER_THAN", _vmath_value(ng, "DOT_PRODUCT", n, i["Position"]), dist)
    cut = _math(ng, "MULTIPLY", beyond, i["Use Plane"])
    ng.links.new(_math(ng, "MULTIPLY", keep, _math(ng, "SUBTRACT", 1.0, cut)), o["Keep"])


def _vmath_value(ng, op, a, b):
    """A Vector Math node's scalar result (dot product)."""
    n = ng.nodes.new("ShaderNodeVectorMath")
    n.operation = op
    ng.links.new(a, n.inputs[0])
    ng.links.new(b, n.inputs[1])
    return n.outputs["Value"]


def _build_extinction(ng):
    """SPEC 4: sigma = -ln(1 - min(alpha, 1 - 1e-6)) / d0, per metre for d0 in mm (the
    logarithm times -1000 / d0, a driven constant Cycles folds)."""
    _socket(ng, "Alpha", "INPUT", default=0.0)
    _socket(ng, "Unit Distance mm", "INPUT", default=1.0)
    _socket(ng, "Extinction", "OUTPUT")
    i, o = _io(ng)
    transmit = _math(ng, "SUBTRACT", 1.0, _math(ng, "MINIMUM", i["Alpha"], ALPHA_CLAMP))
    per_ln = _math(ng, "DIVIDE", -1e3, i["Unit Distance mm"])
    ng.links.new(_math(ng, "MULTIPLY", _math(ng, "LOGARITHM", transmit, 2.718281828459045), per_ln),
                 o["Extinction"])


def _build_fusion(ng):
    """SPEC 5 and 4 over CT, PET and MR (transfer.fuse_shares with fusion_shares): fused
    extinction (per metre) and emission sigma_f * C_f. MR Weight 0 is SPEC 5 exactly."""
    for label in FUSED:
        _socket(ng, f"{label} Alpha", "INPUT", default=0.0)
        _socket(ng, f"{label} Colour", "INPUT", kind="NodeSocketColor")
    _socket(ng, "Ratio", "INPUT", default=0.5)
    _socket(ng, "MR Weight", "INPUT", default=0.0)
    _socket(ng, "Unit Distance mm", "INPUT", default=1.0)
    _socket(ng, "Extinction", "OUTPUT")
    _socket(ng, "Emission", "OUTPUT", kind="NodeSocketColor")
    i, o = _io(ng)
    rest = _math(ng, "SUBTRACT", 1.0, i["MR Weight"])        # CT and PET share 1 - m
    shares = {"PET": _math(ng, "MULTIPLY", rest, i["Ratio"]),
              "CT": _math(ng, "MULTIPLY", rest, _math(ng, "SUBTRACT", 1.0, i["Ratio"])),
              "MR": i["MR Weight"]}
    alpha_f = premult = None
    for label in FUSED:
        w = _math(ng, "MULTIPLY", shares[label], i[f"{label} Alpha"])
        c = _vmath(ng, "SCALE", i[f"{label} Colour"], scale=w)
        alpha_f = w if alpha_f is None else _math(ng, "ADD", alpha_f, w)
        premult = c if premult is None else _vmath(ng, "ADD", premult, c)
    extinction = ng.nodes.new("ShaderNodeGroup")
    extinction.node_tree = ensure_group("Opacity to Extinction")
    ng.links.new(alpha_f, extinction.inputs["Alpha"])
    ng.links.new(i["Unit Distance mm"], extinction.inputs["Unit Distance mm"])
    sigma = extinction.outputs["Extinction"]
    per_alpha = _math(ng, "DIVIDE", sigma, _math(ng, "MAXIMUM", alpha_f, 1e-12))
    ng.links.new(sigma, o["Extinction"])
    ng.links.new(_vmath(ng, "SCALE", premult, scale=per_alpha), o["Emission"])


# The LH Region group's inputs per slot and the region property each follows: the group's
# sockets and the material's drivers both read this one table.
LH_SLOT_INPUTS = {"FL Low": "fl_lo", "FL High": "fl_hi", "FH Low": "fh_lo", "FH High": "fh_hi",
                  "Colour": "colour", "Opacity": "opacity"}


def lh_slot_socket(n: int, name: str) -> str:
    """The LH Region input of slot n (from 1) for LH_SLOT_INPUTS key `name`."""
    return f"R{n} {name}"


def _build_lh_region(ng):
    """transfer.region_alpha_colour: MAX_LH_REGIONS rectangles over (FL, FH); alpha is the
    largest opacity of the rectangles holding the sample, colour their opacity-weighted mean.
    An unused slot has opacity 0."""
    _socket(ng, "FL", "INPUT", default=0.0)
    _socket(ng, "FH", "INPUT", default=0.0)
    for n in range(1, MAX_LH_REGIONS + 1):
        for name in LH_SLOT_INPUTS:
            kind = "NodeSocketColor" if name == "Colour" else "NodeSocketFloat"
            _socket(ng, lh_slot_socket(n, name), "INPUT", kind=kind,
                    default=0.0 if kind == "NodeSocketFloat" else None)
    _socket(ng, "Alpha", "OUTPUT")
    _socket(ng, "Colour", "OUTPUT", kind="NodeSocketColor")
    i, o = _io(ng)
    alpha = weight = premult = None
    for n in range(1, MAX_LH_REGIONS + 1):
        r = lambda name: i[lh_slot_socket(n, name)]
        # x >= lo is 1 - (x < lo); x <= hi is 1 - (x > hi): edges belong to the region.
        tests = [_math(ng, "SUBTRACT", 1.0, _math(ng, "LESS_THAN", i["FL"], r("FL Low"))),
                 _math(ng, "SUBTRACT", 1.0, _math(ng, "GREATER_THAN", i["FL"], r("FL High"))),
                 _math(ng, "SUBTRACT", 1.0, _math(ng, "LESS_THAN", i["FH"], r("FH Low"))),
                 _math(ng, "SUBTRACT", 1.0, _math(ng, "GREATER_THAN", i["FH"], r("FH High")))]
        inside = _math(ng, "MULTIPLY", _math(ng, "MULTIPLY", tests[0], tests[1]),
                       _math(ng, "MULTIPLY", tests[2], tests[3]))
        w = _math(ng, "MULTIPLY", inside, _math(ng, "ADD", r("Opacity"), 0.0, clamp=True))
        c = _vmath(ng, "SCALE", r("Colour"), scale=w)
        alpha = w if alpha is None else _math(ng, "MAXIMUM", alpha, w)
        weight = w if weight is None else _math(ng, "ADD", weight, w)
        premult = c if premult is None else _vmath(ng, "ADD", premult, c)
    ng.links.new(alpha, o["Alpha"])
    inv = _math(ng, "DIVIDE", 1.0, _math(ng, "MAXIMUM", weight, 1e-12))
    ng.links.new(_vmath(ng, "SCALE", premult, scale=inv), o["Colour"])


# kind -> (version, builder). A group's version goes up when its builder changes, and only
# that group is rebuilt in files made before. History up to 6 (one version for all then):
# 2 Opacity to Extinction; 3 In Grid mask; 4 LH Region; 5 Clip; 6 every group laid out.
# Fusion 7: the MR input and its weight. 7 for Spike TF, Opacity to Extinction, In Grid and
# Clip: fewer nodes on the position and the value (Cycles evaluates them 33 million times a frame).
GROUPS = {
    "LH Region": (6, _build_lh_region),
    "Spike TF": (7, _build_spike),
    "Opacity to Extinction": (7, _build_extinction),
    "In Grid": (7, _build_in_grid),
    "Clip": (7, _build_clip),
    "Fusion": (7, _build_fusion),
    **{f"LUT {name}": (6, lambda ng, n=name: _build_lut(ng, n)) for name in LUTS},
}


def group_version(kind: str) -> int:
    return GROUPS[kind][0]


def is_current(ng) -> bool:
    """Whether a node group of ours is at its kind's version (False for one not ours)."""
    kind = ng.name[len(PREFIX):] if ng is not None and ng.name.startswith(PREFIX) else None
    return kind in GROUPS and ng.get("petct_version", 0) >= group_version(kind)


def versioned_group(name: str, tree_type: str, version: int):
    """(node group, ready): the group `name` when it is at `version` already (ready), else
    a new or emptied one of tree_type for the caller to build and stamp with the version."""
    ng = bpy.data.node_groups.get(name)
    if ng is not None and ng.get("petct_version", 0) >= version:
        return ng, True
    if ng is None:
        ng = bpy.data.node_groups.new(name, tree_type)
    else:
        ng.nodes.clear()
        ng.interface.clear()
    return ng, False


def ensure_group(kind: str):
    """The node group for `kind`, built or upgraded to its version; one copy only."""
    ng, ready = versioned_group(PREFIX + kind, "ShaderNodeTree", group_version(kind))
    if ready:
        return ng
    GROUPS[kind][1](ng)
    layout(ng)
    ng["petct_version"] = group_version(kind)
    return ng


def layout(ng, dx: float = 220.0, dy: float = 180.0):
    """Place each node by its depth from the group input (columns, left to right) and its
    order within the column, so that a user opening the group sees the math as a flow
    rather than a pile at the origin."""
    incoming = {n.name: [] for n in ng.nodes}
    for link in ng.links:
        incoming[link.to_node.name].append(link.from_node.name)
    depth: dict = {}

    def depth_of(name, seen=()):
        if name not in depth:
            parents = [p for p in incoming[name] if p not in seen]
            depth[name] = 1 + max((depth_of(p, seen + (name,)) for p in parents), default=-1)
        return depth[name]
    for n in ng.nodes:
        depth_of(n.name)
    columns: dict = {}
    for n in ng.nodes:
        columns.setdefault(depth[n.name], []).append(n)
    last = max(columns)
    for col, nodes in columns.items():
        for row, n in enumerate(nodes):
            x = dx * (last + 1) if n.bl_idname == "NodeGroupOutput" else dx * col
            n.location = (x, -dy * row + dy * (len(nodes) - 1) / 2)
