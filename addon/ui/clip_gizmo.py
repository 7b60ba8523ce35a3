"""The clip box's handles in the viewport: six arrows on the faces of the kept box of the active
study (red, green, blue by axis, as Blender colours its axes), each dragged along its axis to
move that face, like the face handles of Blender's cage gizmos; with the clip plane on, a
yellow arrow along its normal moves the plane. They edit the study's own
clip_min / clip_max (fractions of its box), so every renderer and the segment surfaces follow.
Shown with the viewport's gizmos, for the active study, while its Handles setting is on."""
import bpy
import numpy as np
from mathutils import Matrix, Vector
from ..core.clipping import object_box

AXIS_COLOURS = ((1.0, 0.2, 0.32), (0.54, 0.86, 0.0), (0.16, 0.56, 1.0))   # Blender's theme axes
MIN_GAP = 0.01   # a face stops this fraction short of the opposite one: the box never inverts


def _study(context):
    obj = context.active_object
    if obj is None or obj.type != "VOLUME" or not obj.petct.is_study:
        return None
    return obj


def handle_frames(obj) -> list:
    """Per handle (axis, side): (base point, unit direction, extent) in world metres; the
    arrow's offset along the direction from the base is the face's fraction times the extent.
    The max face's base is the box's low face (offset = clip_max x extent); the min face's
    base is its high face, pointing back (offset = (1 - clip_min) x extent): both point out."""
    box = object_box(obj.petct.index_maps())
    if box is None:
        return []
    lo, hi = box
    size = hi - lo
    m = np.array(obj.matrix_world)
    cmin, cmax = np.array(obj.petct.clip_min), np.array(obj.petct.clip_max)
    mid = lo + size * (np.minimum(cmin, cmax) + np.maximum(cmin, cmax)) / 2
    frames = []
    for axis in range(3):
        column = m[:3, axis]
        length = float(np.linalg.norm(column))
        extent = length * float(size[axis])
        for side in ("max", "min"):
            base = mid.copy()
            base[axis] = lo[axis] if side == "max" else hi[axis]
            direction = column / length * (1.0 if side == "max" else -1.0)
            frames.append((axis, side, m[:3, :3] @ base + m[:3, 3], direction, extent))
    return frames


PLANE_COLOUR = (1.0, 0.8, 0.2)


def plane_frame(obj):
    """The clip plane's handle: (base point, unit direction, half extent) in world metres,
    or None without a plane. The plane keeps n . p <= n . centre + offset x half (SPEC of
    core/clipping, object space); the arrow runs along n from centre - n half, so its offset
    (offset + 1) x half puts its start on the plane."""
    p = obj.petct
    n = np.asarray(p.clip_plane_normal, float)
    box = object_box(p.index_maps())
    if not p.use_clip_plane or box is None or not np.linalg.norm(n) > 0:
        return None
    n = n / np.linalg.norm(n)
    lo, hi = box
    half = 0.5 * float(np.abs(hi - lo) @ np.abs(n))
    m = np.array(obj.matrix_world)
    world_n = m[:3, :3] @ n
    scale = float(np.linalg.norm(world_n))
    base = m[:3, :3] @ ((lo + hi) / 2 - n * half) + m[:3, 3]
    return base, world_n / scale, half * scale


def _plane_getter(obj_name):
    def get():
        obj = bpy.data.objects.get(obj_name)
        frame = plane_frame(obj) if obj is not None else None
        return 0.0 if frame is None else float((obj.petct.clip_plane_offset + 1.0) * frame[2])
    return get


def _plane_setter(obj_name):
    def set_(value):
        obj = bpy.data.objects.get(obj_name)
        frame = plane_frame(obj) if obj is not None else None
        if frame is not None and frame[2] > 0:
            obj.petct.clip_plane_offset = float(np.clip(float(value) / frame[2] - 1.0, -1.0, 1.0))
    return set_


def _getter(obj_name, axis, side):
    def get():
        obj = bpy.data.objects.get(obj_name)
        frame = _frame(obj, axis, side)
        if frame is None:
            return 0.0
        fraction = obj.petct.clip_max[axis] if side == "max" else 1.0 - obj.petct.clip_min[axis]
        return float(fraction * frame[4])
    return get


def _setter(obj_name, axis, side):
    def set_(value):
        obj = bpy.data.objects.get(obj_name)
        frame = _frame(obj, axis, side)
        if frame is None or frame[4] <= 0:
            return
        fraction = float(value) / frame[4]
        p = obj.petct
        if side == "max":
            p.clip_max[axis] = float(np.clip(fraction, p.clip_min[axis] + MIN_GAP, 1.0))
        else:
            p.clip_min[axis] = float(np.clip(1.0 - fraction, 0.0, p.clip_max[axis] - MIN_GAP))
    return set_


def _frame(obj, axis, side):
    if obj is None:
        return None
    return next((f for f in handle_frames(obj) if f[0] == axis and f[1] == side), None)


class PETCT_GGT_clip_box(bpy.types.GizmoGroup):
    bl_idname = "PETCT_GGT_clip_box"
    bl_label = "PET/CT Clip Box"
    bl_space_type = "VIEW_3D"
    bl_region_type = "WINDOW"
    bl_options = {"3D", "PERSISTENT"}

    @classmethod
    def poll(cls, context):
        obj = _study(context)
        return obj is not None and obj.petct.clip_handles and obj.visible_get()

    def setup(self, context):
        obj = _study(context)
        self.study_name = obj.name
        self.handles = []
        for axis in range(3):
            for side in ("max", "min"):
                gz = self.gizmos.new("GIZMO_GT_arrow_3d")
                gz.target_set_handler("offset", get=_getter(obj.name, axis, side), set=_setter(obj.name, axis, side))
                gz.draw_style = "BOX"
                gz.color = AXIS_COLOURS[axis]
                gz.alpha = 0.8
                gz.color_highlight = (1.0, 1.0, 1.0)
                gz.alpha_highlight = 1.0
                gz.scale_basis = 0.6
                self.handles.append((axis, side, gz))
        gz = self.gizmos.new("GIZMO_GT_arrow_3d")
        gz.target_set_handler("offset", get=_plane_getter(obj.name), set=_plane_setter(obj.name))
        gz.color, gz.alpha = PLANE_COLOUR, 0.8
        gz.color_highlight, gz.alpha_highlight = (1.0, 1.0, 1.0), 1.0
        gz.scale_basis = 0.6
        self.plane_handle = gz

    def refresh(self, context):
        obj = _study(context)
        if obj is None:
            return
        if obj.name != self.study_name:     # another study made active: its own handles
            for axis, side, gz in self.handles:
                gz.target_set_handler("offset", get=_getter(obj.name, axis, side), set=_setter(obj.name, axis, side))
            self.plane_handle.target_set_handler("offset", get=_plane_getter(obj.name), set=_plane_setter(obj.name))
            self.study_name = obj.name
        plane = plane_frame(obj)
        self.plane_handle.hide = plane is None
        if plane is not None:
            rotation = Vector(plane[1]).to_track_quat("Z", "Y").to_matrix().to_4x4()
            self.plane_handle.matrix_basis = Matrix.Translation(Vector(plane[0])) @ rotation
        frames = {(f[0], f[1]): f for f in handle_frames(obj)}
        for axis, side, gz in self.handles:
            frame = frames.get((axis, side))
            gz.hide = frame is None
            if frame is not None:
                _, _, base, direction, _extent = frame
                rotation = Vector(direction).to_track_quat("Z", "Y").to_matrix().to_4x4()
                gz.matrix_basis = Matrix.Translation(Vector(base)) @ rotation

    def draw_prepare(self, context):
        self.refresh(context)


GIZMO_CLASSES = (PETCT_GGT_clip_box,)
