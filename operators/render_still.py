import bpy
from bpy.props import StringProperty

from ..addon.core.errors import InputError
from .common import StudyOperator


class PETCT_OT_render_reference(StudyOperator, bpy.types.Operator):
    """Render the active study with the reference ray marcher into an image"""
    bl_idname = "petct.render_reference"
    bl_label = "Render Reference"

    filepath: StringProperty(subtype="FILE_PATH", default="//petct_reference.png")

    def execute(self, context):
        from ..addon import study
        from ..addon.core.imageio import write_png
        try:
            image = study.render_reference(context.scene, context.active_object)
            write_png(image, bpy.path.abspath(self.filepath))
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"reference image written to {self.filepath}")
        return {"FINISHED"}
