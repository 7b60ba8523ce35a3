"""Render an animation of the active study from the UI (PNG frames and an MP4)."""
import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ..addon.core.modality import enum_items as _modality_items

from ..addon.core.errors import InputError
from .common import StudyOperator


class PETCT_OT_animate(StudyOperator, bpy.types.Operator):
    """Render a turntable, TF sweep, fusion sweep or clip fly-through as PNG frames and an MP4; finished frames are kept, so a stopped run resumes"""
    bl_idname = "petct.animate"
    bl_label = "Render Animation"
    bl_options = {"REGISTER"}

    kind: EnumProperty(name="Kind", default="turntable", items=[
        ("turntable", "Turntable", "Orbit the camera once around the study"),
        ("tf-sweep", "TF Sweep", "Move the spike centre from one value to another"),
        ("fusion-sweep", "Fusion Sweep", "Fusion ratio from CT (0) to PET (1)"),
        ("clip", "Clip Fly-through", "Move the box clip through the study (preview engine)")])
    frames: IntProperty(name="Frames", default=48, min=1, max=10000)
    engine: EnumProperty(name="Engine", default="preview", items=[
        ("preview", "Preview", "Fast drafts with the slicing preview"), ("eevee", "EEVEE", ""),
        ("cycles", "Cycles", ""), ("reference", "Reference", "The numpy ray marcher (slow)")])
    start: FloatProperty(name="From", default=-200.0, description="TF sweep: first spike centre")
    end: FloatProperty(name="To", default=1200.0, description="TF sweep: last spike centre")
    modality: EnumProperty(name="Modality", default="ct", items=_modality_items())
    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="//animation/")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..addon import animate
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            record = animate.animate_scene(
                context.scene, self.kind, self.frames, bpy.path.abspath(self.directory), self.engine,
                start=self.start, end=self.end, modality=self.modality,
                progress=lambda f: wm.progress_update(int(100 * f)))
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        self.report({"INFO"}, f"{record['count']} frames ({record['rendered']} rendered) and {record.get('mp4', 'no MP4')}")
        return {"FINISHED"}
