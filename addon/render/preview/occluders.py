"""What can hide the study or be hidden by it in a viewport: the visible meshes (and curves,
text, metaballs) drawn solid, as depth-only batches the slices are depth-tested against."""
import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...host import caches
from .programs import _matrix, depth_shader
from ...scene.study import world_box


def _draw_occluder_depth(occluders, view_projection):
    """The occluding meshes' depth into the bound framebuffer (no colour), so that the
    planes behind them fail the depth test: a mesh in front hides the study, and opaque
    tissue in front of a mesh hides the mesh (the planes composite over it)."""
    shader = depth_shader()
    shader.bind()
    gpu.state.color_mask_set(False, False, False, False)
    gpu.state.depth_test_set("LESS_EQUAL")
    gpu.state.depth_mask_set(True)
    for batch, matrix in occluders:
        shader.uniform_float("ModelViewProjectionMatrix", _matrix(view_projection @ np.asarray(matrix, float)))
        batch.draw(shader)
    gpu.state.color_mask_set(True, True, True, True)
    gpu.state.depth_mask_set(False)


OCCLUDER_TYPES = ("MESH", "CURVE", "SURFACE", "META", "FONT")
_occluder_cache = caches.cache("preview occluders")   # object name -> ((data name, evaluated bounds), batch)


def occluder_batches(context, studies) -> list:
    """(batch, world matrix) of every visible object drawn solid in this viewport, other
    than the studies: what can hide the study or be hidden by it. None in wireframe
    shading or X-ray, where Blender draws meshes see-through."""
    space = context.space_data
    shading = getattr(space, "shading", None)
    if shading is not None and (shading.type == "WIREFRAME" or shading.show_xray):
        return []
    names = {o.name for o in studies}
    depsgraph = context.evaluated_depsgraph_get()
    box = world_box(studies)
    out = []
    for obj in context.visible_objects:
        if obj.type not in OCCLUDER_TYPES or obj.name in names or obj.display_type in ("WIRE", "BOUNDS"):
            continue
        evaluated = obj.evaluated_get(depsgraph)
        if box is not None and _encloses(evaluated, *box):
            continue    # a room or a default cube around the study: it must not hide it
        # The data's name and the evaluated bounds: a modifier's output can change with no
        # geometry update reported (a segment surface meshed once its mask grid has loaded).
        signature = (obj.data.name if obj.data is not None else "",
                     tuple(round(v, 7) for corner in evaluated.bound_box for v in corner))
        cached = _occluder_cache.get(obj.name)
        if cached is None or cached[0] != signature:
            cached = _occluder_cache[obj.name] = (signature, _mesh_batch(evaluated))
        if cached[1] is not None:
            out.append((cached[1], np.array(obj.matrix_world)))
    return out


def _encloses(obj_eval, lo, hi) -> bool:
    """Whether the object's bounds (world) hold the whole box [lo, hi]."""
    m = np.array(obj_eval.matrix_world)
    pts = np.array([(m @ np.array([*c, 1.0]))[:3] for c in obj_eval.bound_box])
    return bool(np.all(pts.min(axis=0) <= lo) and np.all(pts.max(axis=0) >= hi))


def _mesh_batch(obj_eval):
    """The evaluated object's triangles as a depth-only batch (None if it has none)."""
    try:
        mesh = obj_eval.to_mesh()
    except RuntimeError:
        return None
    try:
        mesh.calc_loop_triangles()
        if not len(mesh.loop_triangles):
            return None
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        tri = np.empty(len(mesh.loop_triangles) * 3, np.int32)
        mesh.loop_triangles.foreach_get("vertices", tri)
    finally:
        obj_eval.to_mesh_clear()
    return batch_for_shader(depth_shader(), "TRIS", {"pos": co.reshape(-1, 3)}, indices=tri.reshape(-1, 3))


@bpy.app.handlers.persistent
def _forget_changed_geometry(scene, depsgraph):
    """depsgraph_update_post handler: drop the batches of objects whose geometry changed."""
    for update in depsgraph.updates:
        if update.is_updated_geometry and isinstance(update.id, bpy.types.Object):
            _occluder_cache.pop(update.id.name, None)
