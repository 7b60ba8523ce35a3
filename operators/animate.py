"""Render Animation from the panel: a turntable, TF sweep, fusion sweep or clip fly-through as
PNG frames and an MP4, one frame per step of a modal operator (the UI stays live between
frames, progress in the status bar, Esc stops after the frame being rendered). Finished frames
are kept, as Blender's own Ctrl+F12 keeps them: a run again resumes. The scene's settings,
the study and its camera are as they were afterwards, whatever the outcome."""
import time

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..addon.core import animation, engines
from ..addon.core.errors import InputError
from ..addon.core.modality import enum_items as _modality_items
from .common import StudyOperator, report_from_modal
from ..addon.scene import render_settings
from ..addon.commands import animate

KINDS = [(name, label, text) for name, (label, text) in animation.KINDS.items()]
KIND_FIELDS = animation.FIELDS    # the fields each kind has (besides frames, engine, size and folder)


class PETCT_OT_animate(StudyOperator, bpy.types.Operator):
    """Render a turntable, TF sweep, fusion sweep or clip fly-through as PNG frames and an MP4;
    finished frames are kept, so a stopped run resumes (Esc stops)"""
    bl_idname = "petct.animate"
    bl_label = "Render Animation"
    bl_options = {"REGISTER"}

    kind: EnumProperty(name="Kind", default="turntable", items=KINDS)
    frames: IntProperty(name="Frames", default=48, min=1, max=10000)
    engine: EnumProperty(name="Engine", default="preview", items=engines.enum_items())
    samples: IntProperty(name="Samples", default=0, min=0, max=65536,
                         description="Cycles or EEVEE samples (0: the extension's default)")
    use_scene_size: BoolProperty(name="Scene Resolution", default=True,
                                 description="The scene's resolution and percentage (Output properties)")
    width: IntProperty(name="Width", default=512, min=16, max=16384)
    height: IntProperty(name="Height", default=512, min=16, max=16384)
    start: FloatProperty(name="From", default=-200.0, description="First spike centre")
    end: FloatProperty(name="To", default=1200.0, description="Last spike centre")
    modality: EnumProperty(name="Modality", default="ct", items=_modality_items())
    axis: EnumProperty(name="Axis", default="y", items=[("x", "X", "Left to right"), ("y", "Y", "Front to back"),
                                                         ("z", "Z", "Feet to head")])
    directory: StringProperty(name="Folder", subtype="DIR_PATH", default="//animation/")

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "kind")
        for name in KIND_FIELDS[self.kind]:
            layout.prop(self, name)
        layout.prop(self, "frames")
        layout.prop(self, "engine")
        if self.engine in ("cycles", "eevee", engines.AUTO):
            layout.prop(self, "samples")
        layout.prop(self, "use_scene_size")
        if self.use_scene_size:
            w, h = render_settings.render_size(context.scene)
            layout.label(text=f"{w} x {h} px", icon="RESTRICT_RENDER_OFF")
        else:
            col = layout.column(align=True)
            col.prop(self, "width")
            col.prop(self, "height", text="Height")
        layout.prop(self, "directory")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self, width=360)

    def _plan(self, context):
        size = render_settings.render_size(context.scene) if self.use_scene_size else (self.width, self.height)
        tf = self.kind == "tf-sweep"
        settings, todo = animate.plan_animation(
            context.scene, self.kind, self.frames, bpy.path.abspath(self.directory), self.engine, size,
            self.samples or None, self.start if tf else None, self.end if tf else None, self.modality, self.axis)
        return settings, todo

    def execute(self, context):
        try:
            settings, todo = self._plan(context)
            self._out = bpy.path.abspath(self.directory)
            if context.window is None or bpy.app.background:    # scripts: frame after frame
                animate.render_frames(context.scene, settings, self._out, todo)
                return self._done(animate.finish(settings, self._out, len(todo)))
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self._settings, self._todo, self._rendered = settings, todo, 0
        self._steps = animate.frame_steps(context.scene, settings, self._out, todo)
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.05, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._stop(context)
            report_from_modal("WARNING", f"animation stopped after {self._rendered} of {len(self._todo)} frames "
                                         "(they are kept: Render Animation again resumes)")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            t = time.perf_counter()
            while time.perf_counter() - t < 0.05:          # one frame at least, then the UI again
                context.window_manager.progress_update(int(100 * next(self._steps)))
                self._rendered += 1
        except StopIteration:
            self._stop(context)
            try:
                return self._done(animate.finish(self._settings, self._out, len(self._todo)))
            except (InputError, OSError, ValueError) as e:
                report_from_modal("ERROR", str(e))
                return {"CANCELLED"}
        except (InputError, OSError, ValueError) as e:
            self._stop(context)
            report_from_modal("ERROR", str(e))
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._steps.close()         # restores the study, camera and settings

    def _done(self, record) -> set:
        self.report({"INFO"}, f"{record['count']} frames ({record['rendered']} rendered, {record['size'][0]}x"
                              f"{record['size'][1]}) and {record.get('mp4', 'no MP4')}")
        return {"FINISHED"}
