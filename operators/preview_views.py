"""Orthogonal views of the preview: an axial, coronal or sagittal slab of the study."""
import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty

from ..addon.core import slicing
from ..addon.core.errors import InputError
from .common import StudyOperator

VIEW_ITEMS = [(v, v.title(), f"{v.title()} slab through the fused study") for v in slicing.ORTHO_VIEWS]


class PETCT_OT_orthogonal_view(StudyOperator, bpy.types.Operator):
    """Clip the study to a thin slab and look at it along the slab's axis"""
    bl_idname = "petct.orthogonal_view"
    bl_label = "Orthogonal View"

    view: EnumProperty(name="View", items=VIEW_ITEMS, default="axial")
    centre: FloatProperty(name="Position", min=0.0, max=1.0, default=0.5,
                          description="Slab centre as a fraction across the study")
    thickness: FloatProperty(name="Thickness", min=0.0, max=1.0, default=0.05,
                             description="Slab thickness as a fraction of the study")

    def execute(self, context):
        p = context.active_object.petct
        try:
            p.clip_min, p.clip_max = slicing.slab_clip(self.view, self.centre, self.thickness)
        except (InputError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        rv3d = getattr(context, "region_data", None)
        if rv3d is not None:  # align the viewport; headless callers just get the clip
            from mathutils import Matrix
            _, forward, up = slicing.ORTHO_VIEWS[self.view]
            rot = np.eye(3)
            rot[:, 0], rot[:, 1], rot[:, 2] = np.cross(forward, up), up, -forward
            rv3d.view_rotation = Matrix(rot.tolist()).to_quaternion()
            rv3d.view_perspective = "ORTHO"
        return {"FINISHED"}


class PETCT_OT_clear_clip(StudyOperator, bpy.types.Operator):
    """Show the whole study again (no box clip, no clip plane)"""
    bl_idname = "petct.clear_clip"
    bl_label = "Clear Clipping"

    def execute(self, context):
        p = context.active_object.petct
        p.clip_min, p.clip_max, p.use_clip_plane = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), False
        return {"FINISHED"}
