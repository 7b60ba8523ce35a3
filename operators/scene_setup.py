"""The scene around a study: the render engine that can show it, and a camera framing it."""
import bpy

from .common import StudyOperator, reported
from ..addon.host import engines
from ..addon.scene import render_settings
from ..addon.scene import study


class PETCT_OT_use_eevee(bpy.types.Operator):
    """Render the scene with EEVEE: this Blender's Cycles renders no volume grids (the study would be black)"""
    bl_idname = "petct.use_eevee"
    bl_label = "Use EEVEE"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        context.scene.render.engine = engines.blender_id("eevee")
        render_settings.sync(context.scene)
        self.report({"INFO"}, "render engine: EEVEE (volume settings from the study's data)")
        return {"FINISHED"}


class PETCT_OT_frame_camera(StudyOperator, bpy.types.Operator):
    """Move the scene's camera, keeping its direction, so that the studies fill its frame (its clip range around them only)"""
    bl_idname = "petct.frame_camera"
    bl_label = "Frame Camera on Study"

    @classmethod
    def poll(cls, context):
        return context.scene.camera is not None and super().poll(context)

    def execute(self, context):
        return reported(self, lambda: study.frame_camera(context.scene))


class PETCT_OT_select_study(bpy.types.Operator):
    """Make this study the active object: the panel shows what it holds"""
    bl_idname = "petct.select_study"
    bl_label = "Select Study"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(options={"SKIP_SAVE"})

    def execute(self, context):
        obj = context.scene.objects.get(self.name)
        if obj is None:
            self.report({"ERROR"}, f"no object {self.name!r} in this scene")
            return {"CANCELLED"}
        for other in context.view_layer.objects:
            other.select_set(False)
        context.view_layer.objects.active = obj
        obj.select_set(True)
        return {"FINISHED"}


SCENE_OPERATORS = (PETCT_OT_use_eevee, PETCT_OT_frame_camera, PETCT_OT_select_study)
