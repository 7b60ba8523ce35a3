"""The study's cut on its segment surfaces: a Geometry Nodes modifier on each surface deletes
what the clip removes. Its test is the material's Clip group built into a geometry node tree
by the same function (nodes/groups._build_clip: core/clipping.py in the study's object space,
where the surfaces are meshed), driven by the same clipping properties, so the viewport (the
preview's occluders are the evaluated surfaces), EEVEE and Cycles cut a surface where they
cut the volume."""
from .groups import PREFIX, _build_clip, group_version, layout, versioned_group
from .material import _drive

GEOMETRY_CLIP_GROUP = PREFIX + "Clip (Geometry)"
SURFACE_CLIP_PREFIX = PREFIX + "Clip Surface "
SURFACE_CLIP_MODIFIER = "PET/CT Clip"
SURFACE_CLIP_VERSION = 1
# The Clip group's inputs driven by the study's properties (per channel for vectors).
DRIVEN_VECTORS = (("Clip Min", "clip_min"), ("Clip Max", "clip_max"), ("Plane Normal", "clip_plane_normal"))
DRIVEN_SCALARS = (("Use Plane", "use_clip_plane"), ("Plane Offset", "clip_plane_offset"))


def _geometry_clip_group():
    """The Clip group's nodes (shader math nodes run in geometry trees too) as a geometry group."""
    ng, ready = versioned_group(GEOMETRY_CLIP_GROUP, "GeometryNodeTree", group_version("Clip"))
    if not ready:
        _build_clip(ng)
        layout(ng)
        ng["petct_version"] = group_version("Clip")
    return ng


def surface_clip_group(study, study_lo, study_size):
    """The study's surface cut: geometry -> geometry without the points its clip removes
    (with their faces). One group per study, shared by its surfaces; the box is constant,
    the cut driven inside the group (a modifier's own inputs changed form in Blender 5.2)."""
    ng, ready = versioned_group(SURFACE_CLIP_PREFIX + study.name, "GeometryNodeTree", SURFACE_CLIP_VERSION)
    if not ready:
        _build_surface_clip(ng)
        ng["petct_version"] = SURFACE_CLIP_VERSION
    test = ng.nodes["Clip"]
    test.inputs["Study Lo"].default_value = [float(v) for v in study_lo]
    test.inputs["Study Size"].default_value = [float(v) for v in study_size]
    for name, prop in DRIVEN_VECTORS:
        for ch in range(3):
            _drive(test.inputs[name], study, f"petct.{prop}[{ch}]", ch)
    for name, prop in DRIVEN_SCALARS:
        _drive(test.inputs[name], study, f"petct.{prop}", None)
    return ng


def _build_surface_clip(ng):
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    position = ng.nodes.new("GeometryNodeInputPosition")
    test = ng.nodes.new("GeometryNodeGroup")
    test.name = "Clip"
    test.node_tree = _geometry_clip_group()
    ng.links.new(position.outputs["Position"], test.inputs["Position"])
    removed = ng.nodes.new("ShaderNodeMath")
    removed.operation = "LESS_THAN"
    ng.links.new(test.outputs["Keep"], removed.inputs[0])
    removed.inputs[1].default_value = 0.5
    delete = ng.nodes.new("GeometryNodeDeleteGeometry")
    delete.domain = "POINT"
    ng.links.new(gi.outputs["Geometry"], delete.inputs["Geometry"])
    ng.links.new(removed.outputs[0], delete.inputs["Selection"])
    ng.links.new(delete.outputs["Geometry"], go.inputs["Geometry"])
    layout(ng)


def sync_surface_clip(surface, study, study_lo, study_size):
    """The clip modifier on the surface with the study's surface cut group."""
    ng = surface_clip_group(study, study_lo, study_size)
    mod = surface.modifiers.get(SURFACE_CLIP_MODIFIER) or surface.modifiers.new(SURFACE_CLIP_MODIFIER, "NODES")
    if mod.node_group is not ng:
        mod.node_group = ng
    return mod
