"""The study material: ct, pet (and mr) grids -> spike TF, LUT -> fusion -> absorption + emission.

SPEC 6 in Cycles and EEVEE terms: a volume with absorption density sigma_f and emission
sigma_f * C_f (per metre). Every parameter socket is driven by the study object's
property group, so the panel, scripts and keyframes all reach the render.
"""
import bpy

from . import groups
from ..addon.core.modality import BY_KEY, KEYS
from ..addon.core.transfer import MAX_LH_REGIONS
from ..addon.state import clip_of
from ..addon.core.clipping import object_box
from ..addon.core.reference import extent_unit_box

MATERIAL_VERSION = 6  # 2: each modality masked to its own grid; 3: LH regions; 4: clipping; 5: MR;
# 6: In Grid from its extent's centre and half-extent rows
MODALITIES = tuple((k, k) for k in KEYS)   # (property group name, grid name): the same word
OPTIONAL = ("mr",)   # a branch only in studies that hold the grid (the Fusion input stays 0)
CLIP_VECTORS = (("Clip Min", "clip_min"), ("Clip Max", "clip_max"), ("Plane Normal", "clip_plane_normal"))
CLIP_DRIVERS = 3 * len(CLIP_VECTORS) + 2          # three channels each, plus use and offset
SPIKE_INPUTS = (("Centre", "centre"), ("Left Width", "left_width"), ("Right Width", "right_width"),
                ("Alpha Min", "alpha_min"), ("Alpha Max", "alpha_max"), ("Empty Below", "empty_below"))


def _drive(socket, obj, data_path, index=None):
    """Drive socket.default_value (or one channel of it) by a property of obj (a plain
    driver, no Python expression)."""
    if index is None:
        socket.driver_remove("default_value")
        fc = socket.driver_add("default_value")
    else:
        fc = socket.driver_add("default_value", index)
    drv = fc.driver
    drv.type = "AVERAGE"
    for old in list(drv.variables):   # driven again (a re-sync): one variable, not one more
        drv.variables.remove(old)
    var = drv.variables.new()
    var.name = "v"
    var.type = "SINGLE_PROP"
    var.targets[0].id_type = "OBJECT"
    var.targets[0].id = obj
    var.targets[0].data_path = data_path
    return fc


def _group_node(nt, kind, name, x, y):
    n = nt.nodes.new("ShaderNodeGroup")
    n.node_tree = groups.ensure_group(kind)
    n.name = n.label = name
    n.location = (x, y)
    return n


def build_study_material(obj) -> bpy.types.Material:
    """Create (or rebuild in place) the fused material of a study object."""
    props = obj.petct
    name = f"PETCT {obj.name}"
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0) and not mat.use_nodes:  # always on from 5.0
        mat.use_nodes = True
    nt = mat.node_tree
    if nt.animation_data:
        nt.animation_data_clear()
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.location = (900, 0)
    fusion = _group_node(nt, "Fusion", "Fusion", 500, 0)
    coords = nt.nodes.new("ShaderNodeTexCoord")
    coords.location = (-900, 0)
    index_maps = props.index_maps()
    clip = _clip_node(nt, obj, coords, index_maps) if needs_clip(obj) else None
    for row, (prop, grid) in enumerate(MODALITIES):
        if prop in OPTIONAL and grid not in index_maps:
            continue
        y = 300 - row * 600
        style = getattr(props, prop)
        attr = nt.nodes.new("ShaderNodeAttribute")
        attr.attribute_name = grid
        attr.name = attr.label = f"{prop.upper()} grid"
        attr.location = (-500, y)
        spike = _group_node(nt, "Spike TF", f"{prop.upper()} Spike", -100, y)
        lut = _group_node(nt, f"LUT {style.lut}", f"{prop.upper()} LUT", -100, y - 300)
        nt.links.new(attr.outputs["Fac"], spike.inputs["Value"])
        nt.links.new(attr.outputs["Fac"], lut.inputs["Value"])
        for sock, path in SPIKE_INPUTS:
            _drive(spike.inputs[sock], obj, f"petct.{prop}.{path}")
        _drive(lut.inputs["Low"], obj, f"petct.{prop}.window_lo")
        _drive(lut.inputs["High"], obj, f"petct.{prop}.window_hi")
        label = BY_KEY[prop].label
        alpha, colour = spike.outputs["Alpha"], lut.outputs["Colour"]
        if prop == props.lh_modality and props.classified():  # FL/FH grids exist
            alpha, colour = _lh_branch(nt, obj, prop, alpha, colour, y)
        if grid in index_maps:
            alpha = _mask_to_grid(nt, coords, alpha, index_maps[grid], f"{label} In Grid", y)
        if clip is not None:
            alpha = _multiply(nt, alpha, clip.outputs["Keep"], (300, y))
        nt.links.new(alpha, fusion.inputs[f"{label} Alpha"])
        nt.links.new(colour, fusion.inputs[f"{label} Colour"])
    _drive(fusion.inputs["Ratio"], obj, "petct.fusion_ratio")
    _drive(fusion.inputs["MR Weight"], obj, "petct.mr_weight")
    _drive(fusion.inputs["Unit Distance mm"], obj, "petct.unit_distance_mm")
    emission = nt.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    absorb = nt.nodes.new("ShaderNodeVolumeAbsorption")
    absorb.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)  # absorbs all channels alike
    add = nt.nodes.new("ShaderNodeAddShader")
    emission.location, absorb.location, add.location = (700, 150), (700, -150), (800, 0)
    nt.links.new(fusion.outputs["Emission"], emission.inputs["Color"])
    nt.links.new(fusion.outputs["Extinction"], absorb.inputs["Density"])
    nt.links.new(emission.outputs[0], add.inputs[0])
    nt.links.new(absorb.outputs[0], add.inputs[1])
    nt.links.new(add.outputs[0], out.inputs["Volume"])
    mat["petct_version"] = MATERIAL_VERSION
    data = obj.data
    if mat.name not in [m.name for m in data.materials if m]:
        data.materials.clear()
        data.materials.append(mat)
    drive_lh_regions(obj)
    return mat


def material_is_intact(obj) -> bool:
    """Whether the study's material is the one build_study_material makes, with every
    group at its version and every driver valid (a file from another Blender line may
    come without some of them)."""
    mat = obj.data.materials[0] if obj.data.materials else None
    if mat is None or mat.get("petct_version") != MATERIAL_VERSION or mat.node_tree is None:
        return False
    nodes = mat.node_tree.nodes
    branches = [prop for prop, grid in MODALITIES if prop not in OPTIONAL or grid in obj.petct.index_maps()]
    for name in ("Fusion", *(f"{p.upper()} {part}" for p in branches for part in ("Spike", "LUT"))):
        node = nodes.get(name)
        if node is None or not groups.is_current(node.node_tree):
            return False
    has_clip = nodes.get("Clip") is not None
    if needs_clip(obj) and not has_clip:
        return False
    anim = mat.node_tree.animation_data
    drivers = list(anim.drivers) if anim else []
    expected = len(branches) * (len(SPIKE_INPUTS) + 2) + 3 + CLIP_DRIVERS * has_clip  # spike, window, fusion, clip
    return len(drivers) >= expected and all(fc.driver.is_valid for fc in drivers)


def _lh_branch(nt, obj, prop, spike_alpha, lut_colour, y):
    """(alpha, colour) of the modality: the spike and LUT, or, with LH regions on, the LH
    Region group over its FL/FH grids. The switch is a factor (0 or 1) set by
    drive_lh_regions, so turning regions on or off needs no rebuild."""
    attrs = []
    for n, suffix in enumerate(("fl", "fh")):
        a = nt.nodes.new("ShaderNodeAttribute")
        a.attribute_name = f"{prop}_{suffix}"
        a.name = a.label = f"{prop.upper()} {suffix.upper()} grid"
        a.location = (-500, y - 150 - 150 * n)
        attrs.append(a)
    region = _group_node(nt, "LH Region", f"{prop.upper()} LH Region", -100, y - 450)
    nt.links.new(attrs[0].outputs["Fac"], region.inputs["FL"])
    nt.links.new(attrs[1].outputs["Fac"], region.inputs["FH"])
    use = nt.nodes.new("ShaderNodeValue")
    use.name = use.label = "Use LH Regions"
    use.location = (-100, y - 650)
    mix_a = nt.nodes.new("ShaderNodeMix")
    mix_a.data_type = "FLOAT"
    mix_c = nt.nodes.new("ShaderNodeMix")
    mix_c.data_type = "RGBA"
    mix_a.location, mix_c.location = (150, y - 100), (150, y - 300)
    for mix, a, b in ((mix_a, spike_alpha, region.outputs["Alpha"]),
                      (mix_c, lut_colour, region.outputs["Colour"])):
        nt.links.new(use.outputs[0], mix.inputs["Factor"])
        kind = "FLOAT" if mix is mix_a else "RGBA"
        nt.links.new(a, _mix_socket(mix, "A", kind))
        nt.links.new(b, _mix_socket(mix, "B", kind))
    return _mix_socket(mix_a, "Result", "FLOAT", out=True), _mix_socket(mix_c, "Result", "RGBA", out=True)


def _mix_socket(node, name, kind, out=False):
    """The Mix node's socket of its data type (it has one per type, all named alike)."""
    sockets = node.outputs if out else node.inputs
    for sock in sockets:
        if sock.name == name and sock.enabled and (sock.type == "VALUE") == (kind == "FLOAT"):
            return sock
    raise KeyError(name)


def drive_lh_regions(obj):
    """Point the LH Region slots at the study's regions (drivers, so edits and keyframes
    reach the render); unused slots get opacity 0. The switch follows lh_enabled when there
    are regions and is 0 otherwise. Call after regions are added or removed."""
    mat = obj.data.materials[0] if obj.data.materials else None
    if mat is None:
        return
    props = obj.petct
    nodes = mat.node_tree.nodes
    region = nodes.get(f"{props.lh_modality.upper()} LH Region")
    use = nodes.get("Use LH Regions")
    if region is None or use is None:
        return
    count = min(len(props.lh_regions), MAX_LH_REGIONS)
    for n in range(MAX_LH_REGIONS):
        for name, path in groups.LH_SLOT_INPUTS.items():
            sock = region.inputs[groups.lh_slot_socket(n + 1, name)]
            if name == "Colour":
                sock.driver_remove("default_value")
                if n < count:
                    for ch in range(3):
                        _drive(sock, obj, f"petct.lh_regions[{n}].colour[{ch}]", index=ch)
                continue
            if n < count:
                _drive(sock, obj, f"petct.lh_regions[{n}].{path}")
            else:
                sock.driver_remove("default_value")
                sock.default_value = 0.0
    out = use.outputs[0]
    out.driver_remove("default_value")
    if count:
        _drive(out, obj, "petct.lh_enabled")
    else:
        out.default_value = 0.0


def needs_clip(obj) -> bool:
    """Whether the study's material needs its Clip group: a cut is set (study.clip_of, as
    every renderer has it), or the study is animated (a keyframed cut may lie elsewhere on
    the timeline). Without a cut the group only costs time: Cycles evaluates the whole
    shader 33 million times a frame to bound the volume (README, Cutaways: 10-11%)."""
    anim = obj.animation_data
    return clip_of(obj) is not None or (anim is not None and anim.action is not None)


def sync_clip(obj):
    """Rebuild the study's material with its Clip group when a cut is set and the group is
    not there (called when a clip property changes and before an engine renders)."""
    mat = obj.data.materials[0] if obj.data.materials else None
    if mat is not None and mat.node_tree is not None and mat.node_tree.nodes.get("Clip") is None \
            and needs_clip(obj):
        build_study_material(obj)


def _clip_node(nt, obj, coords, index_maps):
    """The Clip group over the object-space position, its box fractions, plane normal,
    offset and switch driven by the study's clipping properties (as the preview reads them)."""
    box = object_box(index_maps)
    if box is None:
        return None
    node = _group_node(nt, "Clip", "Clip", -500, 700)
    node.inputs["Study Lo"].default_value = box[0].tolist()
    node.inputs["Study Size"].default_value = (box[1] - box[0]).tolist()
    nt.links.new(coords.outputs["Object"], node.inputs["Position"])
    for sock, path in CLIP_VECTORS:
        for ch in range(3):
            _drive(node.inputs[sock], obj, f"petct.{path}[{ch}]", index=ch)
    _drive(node.inputs["Use Plane"], obj, "petct.use_clip_plane")
    _drive(node.inputs["Plane Offset"], obj, "petct.clip_plane_offset")
    return node


def _multiply(nt, a, b, location):
    mul = nt.nodes.new("ShaderNodeMath")
    mul.operation = "MULTIPLY"
    mul.location = location
    nt.links.new(a, mul.inputs[0])
    nt.links.new(b, mul.inputs[1])
    return mul.outputs[0]


def _mask_to_grid(nt, coords, alpha, index_map, name, y):
    """alpha x (object position within the grid): the grid's object -> index map as constants."""
    node = _group_node(nt, "In Grid", name, -100, y + 250)
    centre, rows, limit = extent_unit_box(index_map)
    node.inputs["Centre"].default_value = centre.tolist()
    for sock, row in zip(("Row I", "Row J", "Row K"), rows):
        node.inputs[sock].default_value = row.tolist()
    node.inputs["Limit"].default_value = limit
    nt.links.new(coords.outputs["Object"], node.inputs["Position"])
    return _multiply(nt, alpha, node.outputs["Mask"], (150, y))


def rebuild_luts(obj):
    """Point the LUT nodes at the group of the chosen table (called when a LUT changes)."""
    mat = obj.data.materials[0] if obj.data.materials else None
    if mat is None:
        return
    for prop, _grid in MODALITIES:
        node = mat.node_tree.nodes.get(f"{prop.upper()} LUT")
        if node is not None:
            node.node_tree = groups.ensure_group(f"LUT {getattr(obj.petct, prop).lut}")
