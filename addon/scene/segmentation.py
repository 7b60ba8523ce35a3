"""Segments of a study in Blender: mask grids in the study's VDB, one surface mesh each
(Blender's own OpenVDB meshing: a Volume to Mesh modifier on the mask grid, so the surface
follows the file and needs no new dependency), and their measurements (core/voi.py).

The order is files first, then the scene: the new VDB is written (temporary name, then
rename) before any property or object changes, so a bad file leaves the study as it was.
"""
from __future__ import annotations

import json

import bpy
import numpy as np

from ..core import segments as core_segments
from ..core import vdb, voi
from ..core.errors import InputError
from ..host import bundled
from .study import add_grids
from ...nodes.surface_clip import SURFACE_CLIP_MODIFIER, sync_surface_clip
from ..core.clipping import object_box
from . import study
from ..core.modality import KEYS
from ..core import probe

MESH_THRESHOLD = 0.5      # the surface: where the mask is half inside (the VOI rule's edge)
SMOOTH_FACTOR = 0.5       # a light Laplacian pass takes the voxel steps off the surface
SMOOTH_REPEAT = 4
SURFACE_GLOW = 0.6        # emission strength of a segment's surface (see sync_segment)


def patient_grids(obj, names=None) -> dict:
    """The study's grids (all, or those named) in patient space (as imported, before the
    object's transform)."""
    bundled.ensure_bundled_modules("openvdb")
    return vdb.read_vdb(bpy.path.abspath(obj.data.filepath), names)


def read_segments(obj, image_key: str = "ct", allow_outside_data: bool = False, paths=()):
    """Segments from files, rasterised onto (RTSTRUCT) or checked against the study's image
    (`image_key`); returns (segments, notes). Nothing is written."""
    grids = patient_grids(obj, [image_key])
    if image_key not in grids:
        raise InputError(f"the study has no {image_key} grid to place the segmentation on")
    found, notes = [], []
    for path in paths:
        segs, more = core_segments.load_segmentation(path, grids[image_key], allow_outside_data)
        found += segs
        notes += more
    return found, notes


def placed_voi(obj, kind: str, values, name: str):
    """A sphere (x, y, z, r) or box (x0, y0, z0, x1, y1, z1) VOI in patient mm, on the PET's
    lattice (what it measures; the CT's where there is no PET)."""
    grids = patient_grids(obj, ["pet", "ct"])
    image = grids["pet"] if "pet" in grids else grids["ct"]
    if kind == "sphere":
        return core_segments.sphere_segment(image, values[:3], values[3], name)
    return core_segments.box_segment(image, values[:3], values[3:], name)


def add_segments(obj, segs: list, vdb_out: str) -> list[str]:
    """The segments as mask grids in vdb_out (with every grid the study has; each added one
    under a new grid and, where its name is taken, a unique name: core/segments.unique_names)
    and as items and meshes of the study. Returns the grid names given."""
    core_segments.unique_names({item.name for item in obj.petct.segments}, segs)
    names = grid_names(obj.petct, segs)
    add_grids(obj, {n: s.mask for s, n in zip(segs, names)}, vdb_out)
    attach_segments(obj, segs, names)
    return names


def grid_names(props, segs: list) -> list[str]:
    """The VDB grid name of each added segment: the next free seg_N (none is replaced)."""
    taken = {item.grid for item in props.segments}
    names = []
    next_index = 1
    for _s in segs:
        while core_segments.grid_name(next_index) in taken:
            next_index += 1
        name = core_segments.grid_name(next_index)
        taken.add(name)
        names.append(name)
    return names


def attach_segments(obj, segs: list, names: list[str]):
    """The segments (their grids already in the study's VDB under `names`) as the study's
    items, each with its surface."""
    props = obj.petct
    for s, name in zip(segs, names):
        item = next((i for i in props.segments if i.grid == name), None) or props.segments.add()
        item.grid, item.name, item.source, item.label = name, s.name, s.source, int(s.label)
        item.colour = s.colour
        item.volume_ml = float(s.volume_ml)
        item.measurements = ""
        ensure_mesh(obj, item)
    props.active_segment = len(props.segments) - 1
    return names


def ensure_mesh(obj, item):
    """The segment's surface: a mesh object parented to the study whose Volume to Mesh
    modifier meshes the mask grid at its own resolution, smoothed, in the segment's colour."""
    mesh_obj = item.mesh
    if mesh_obj is None or mesh_obj.name not in bpy.data.objects:
        mesh_obj = bpy.data.objects.new(f"Segment {item.name}", bpy.data.meshes.new(f"Segment {item.name}"))
        for coll in obj.users_collection:
            coll.objects.link(mesh_obj)
        mesh_obj.parent = obj
        item.mesh = mesh_obj
    mods = mesh_obj.modifiers
    to_mesh = mods.get("Mask Surface") or mods.new("Mask Surface", "VOLUME_TO_MESH")
    source = mask_source(obj)
    to_mesh.object = source
    to_mesh.grid_name = item.grid
    to_mesh.threshold = MESH_THRESHOLD
    to_mesh.resolution_mode = "GRID"
    to_mesh.adaptivity = 0.0
    to_mesh.use_smooth_shade = True
    smooth = mods.get("Smooth") or mods.new("Smooth", "SMOOTH")
    smooth.factor, smooth.iterations = SMOOTH_FACTOR, SMOOTH_REPEAT
    sync_surface_cut(obj, mesh_obj)
    mesh_obj.data.materials.clear()
    mesh_obj.data.materials.append(segment_material(item))
    sync_segment(item)
    source.update_tag()
    mesh_obj.update_tag()
    return mesh_obj


def sync_surface_cut(obj, mesh_obj):
    """The study's clip on the surface (nodes/surface_clip.py), in the study's object space
    where the surface is meshed; the modifier stays last, after the smoothing."""
    box = object_box(obj.petct.index_maps())
    if box is None:
        return
    sync_surface_clip(mesh_obj, obj, box[0], box[1] - box[0])
    mods = mesh_obj.modifiers
    if mods[-1].name != SURFACE_CLIP_MODIFIER:
        mods.move(mods.find(SURFACE_CLIP_MODIFIER), len(mods) - 1)


def sync_surface_cuts(obj):
    """Every segment surface of the study cut by its clip (a file saved before surfaces had it)."""
    for item in obj.petct.segments:
        mesh_obj = item.mesh
        if mesh_obj is not None and mesh_obj.modifiers.get(SURFACE_CLIP_MODIFIER) is None:
            sync_surface_cut(obj, mesh_obj)


MASK_SOURCE_SUFFIX = " Masks"


def mask_source(obj):
    """What the surfaces mesh: a hidden object sharing the study's Volume data. The study
    itself cannot serve: with the preview on, its viewport proxy (nodes/viewport.py) makes
    it a bounding box in the viewport, and a surface meshed from it would vanish there.
    Sharing the data, it follows every new VDB the study is given."""
    name = obj.name + MASK_SOURCE_SUFFIX
    source = bpy.data.objects.get(name)
    if source is None or source.type != "VOLUME":
        source = bpy.data.objects.new(name, obj.data)
        for coll in obj.users_collection:
            coll.objects.link(source)
        source.parent = obj
    source.data = obj.data
    source.hide_viewport = source.hide_render = source.hide_select = True
    source.display_type = "BOUNDS"
    return source


def segment_material(item):
    """A plain surface in the segment's colour and opacity (Principled BSDF)."""
    name = f"PET/CT Segment {item.name}"
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.use_nodes = True
    bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is None:
        mat.node_tree.nodes.clear()
        bsdf = mat.node_tree.nodes.new("ShaderNodeBsdfPrincipled")
        out = mat.node_tree.nodes.new("ShaderNodeOutputMaterial")
        out.location = (300, 0)
        mat.node_tree.links.new(bsdf.outputs[0], out.inputs[0])
    return mat


def sync_segment(item):
    """Colour, opacity and visibility of the segment's mesh from its properties."""
    mesh_obj = item.mesh
    if mesh_obj is None:
        return
    hidden = not item.show
    mesh_obj.hide_viewport = hidden
    mesh_obj.hide_render = hidden
    mesh_obj.color = (*item.colour, item.opacity)
    for mat in mesh_obj.data.materials:
        if mat is None or not mat.use_nodes:
            continue
        bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (*item.colour, 1.0)
            bsdf.inputs["Alpha"].default_value = item.opacity
            # The study's world is black (SPEC 7's look): a surface glows faintly in its
            # colour so that it shows without lights, and takes the lights a scene adds.
            bsdf.inputs["Emission Color"].default_value = (*item.colour, 1.0)
            bsdf.inputs["Emission Strength"].default_value = SURFACE_GLOW
        mat.diffuse_color = (*item.colour, item.opacity)
        transparent = item.opacity < 1.0
        if hasattr(mat, "surface_render_method"):     # EEVEE Next (4.2 and later)
            mat.surface_render_method = "BLENDED" if transparent else "DITHERED"
        if hasattr(mat, "blend_method"):
            try:
                mat.blend_method = "BLEND" if transparent else "OPAQUE"
            except TypeError:
                pass


def remove_segment(obj, index: int, vdb_out: str):
    """Drop a segment: its grid from the VDB (written anew), its mesh and its item."""
    props = obj.petct
    item = props.segments[index]
    add_grids(obj, {}, vdb_out, drop=(item.grid,))
    if item.mesh is not None:
        mesh = item.mesh.data
        bpy.data.objects.remove(item.mesh, do_unlink=True)
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    props.segments.remove(index)
    props.active_segment = min(props.active_segment, len(props.segments) - 1)


def measure(obj, names=None) -> list[dict]:
    """Measurements of the study's segments (all, or those named), stored on each item for
    the panel and returned as records (core/voi.py); the PET's SUV factor and rule with them."""
    props = obj.petct
    records = []
    items = [i for i in props.segments if names is None or i.name in names]
    if names is not None and len(items) != len(set(names)):
        known = ", ".join(i.name for i in props.segments) or "none"
        raise InputError(f"no segment named {', '.join(sorted(set(names) - {i.name for i in items}))} "
                         f"(the study has: {known})")
    grids = patient_grids(obj, ["pet", "ct", *(i.grid for i in items)])
    pet, ct = grids.get("pet"), grids.get("ct")
    for item in items:
        if item.grid not in grids:
            raise InputError(f"segment {item.name!r}: its grid {item.grid} is missing from the study's VDB")
        seg = core_segments.segment_from_grid(grids[item.grid])
        seg.name = item.name
        record = voi.measure(seg, pet, ct, props.mtv_suv, props.mtv_percent / 100.0)
        if pet is not None:
            record["suv_factor"] = pet.metadata.get("suv_factor")
            record["suv_rule"] = pet.metadata.get("suv_rule", "PET values taken as SUVbw as stored")
        record["rules"] = voi.RULES
        record = voi.rounded(record)
        item.measurements = json.dumps(record)
        records.append(record)
    return records


def stored_record(item) -> dict:
    try:
        return json.loads(item.measurements) if item.measurements else {}
    except ValueError:
        return {}


class ProbeScene:
    """A study's grids in world space, read once, for probing ray after ray (the viewport
    probe calls it on every mouse move)."""

    def __init__(self, obj):
        grids = study.study_grids(obj)
        self.images = {k: grids[k] for k in KEYS if k in grids}
        names = {i.grid: i.name for i in obj.petct.segments}
        self.masks = {names.get(k, k): g for k, g in grids.items() if core_segments.is_mask(g)}
        self.params = obj.petct.to_params()
        self.clip = study.clip_of(obj)

    def ray(self, origin_m, direction, near=0.0, far=np.inf) -> dict:
        return probe.probe_ray(origin_m, direction, self.images, self.params, near, far, self.masks, self.clip)

    def pixel(self, camera, x: int, y: int) -> dict:
        try:
            return probe.probe_pixel(camera, x, y, self.images, self.params, self.masks, self.clip)
        except ValueError as e:
            raise InputError(str(e)) from None


def probe_text(record: dict) -> str:
    """One line for the viewport header: the first visible sample and the ray's SUV maximum."""
    if not record.get("hit"):
        return "PET/CT probe: no study under the cursor"
    parts = []
    for key, label in (("first_visible", "Visible"), ("max_suv", "Max SUV")):
        p = record.get(key)
        if p is None:
            continue
        values = [f"{p['hu']:.0f} HU" if "hu" in p and np.isfinite(p["hu"]) else "",
                  f"SUVbw {p['suv']:.2f}" if "suv" in p and np.isfinite(p["suv"]) else ""]
        where = f" in {', '.join(p['segments'])}" if p["segments"] else ""
        parts.append(f"{label}: {' '.join(v for v in values if v)}{where}")
    return "PET/CT probe - " + "  |  ".join(parts) + "   (Esc / right-click: stop)"
