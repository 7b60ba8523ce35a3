"""LH classification of the active study, with its histogram shown as a Blender image."""
import os

import bpy
from bpy.props import EnumProperty, IntProperty

from ..addon.core.errors import InputError
from .common import StudyOperator


class PETCT_OT_classify_lh(StudyOperator, bpy.types.Operator):
    """Find boundaries by LH histogram (FL/FH along the gradient) and propose a 2D transfer function"""
    bl_idname = "petct.classify_lh"
    bl_label = "Classify (LH)"
    bl_options = {"REGISTER", "UNDO"}

    method: EnumProperty(name="Method", default="region", items=[
        ("region", "Region Space", "Inner/boundary by neighbourhood deviation (paper eq. 3-5)"),
        ("gradient", "Gradient", "Inner/boundary by a gradient magnitude threshold")])
    modality: EnumProperty(name="Modality", default="ct", items=[("ct", "CT", ""), ("pet", "PET", "")])
    depth_groups: IntProperty(name="Depth Groups", min=1, max=16, default=1)

    def execute(self, context):
        from ..addon import commands
        obj = context.active_object
        vdb_path = bpy.path.abspath(obj.data.filepath)
        image_path = os.path.splitext(vdb_path)[0] + f"_lh_{self.modality}.png"
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            record = commands.classify_object(obj, self.method, self.modality, self.depth_groups,
                                              vdb_path, image_path,
                                              progress=lambda f: wm.progress_update(int(100 * f)))
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        name = os.path.basename(image_path)
        image = bpy.data.images.get(name)
        if image is None:
            image = bpy.data.images.load(image_path)
        else:
            image.reload()
        n = sum(1 for r in record["regions"] if r["kind"] == "boundary")
        self.report({"INFO"}, f"LH: {record['boundary_fraction']:.1%} boundary voxels, "
                              f"{n} boundary regions proposed; histogram image {name}")
        return {"FINISHED"}
