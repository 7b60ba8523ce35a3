"""Render Reference: the reference ray marcher from the scene camera, in a worker thread with
progress in the status bar (Esc cancels and writes nothing), shown in an Image Editor as F12
shows its render, and written as a PNG beside the .blend (or where the user chooses in an
unsaved file: never into the process's working folder)."""
import os

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty

from .common import JobOperator
from ..addon.scene import render_settings, study
from ..addon.core import safe_write
from ..addon.core.imageio import write_png

IMAGE_NAME = "PET/CT Reference"


class PETCT_OT_render_reference(JobOperator, bpy.types.Operator):
    """Render the active study with the reference ray marcher (the numbers every engine is
    measured against) at the scene's resolution; Esc cancels"""
    bl_idname = "petct.render_reference"
    bl_label = "Render Reference"
    bl_options = {"REGISTER"}
    what = "The reference render"

    filepath: StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"},
                             description="PNG to write (beside the .blend by default)")
    filter_glob: StringProperty(default="*.png", options={"HIDDEN", "SKIP_SAVE"})
    check_existing: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})
    from_browser: BoolProperty(default=False, options={"HIDDEN", "SKIP_SAVE"})

    def invoke(self, context, event):
        if not self.filepath and not bpy.data.filepath:     # unsaved: the user says where
            self.filepath, self.from_browser = "petct_reference.png", True
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        return super().invoke(context, event)

    def execute(self, context):
        if self.from_browser:                  # back from the file browser: run as a job
            return super().invoke(context, None)
        return super().execute(context)

    def output_path(self) -> str:
        if self.filepath:
            return bpy.path.abspath(self.filepath)
        stem = os.path.splitext(os.path.basename(bpy.data.filepath))[0]
        return os.path.join(os.path.dirname(bpy.data.filepath), f"{stem}_reference.png")

    def prepare(self, context):
        obj = context.active_object
        self._out = safe_write.check_output(self.output_path(), (".png",), [bpy.path.abspath(obj.data.filepath)])
        return study.reference_job(context.scene, obj, render_settings.render_size(context.scene))

    def apply(self, context, image):
        write_png(image, self._out)
        datablock = image_datablock(image)
        self.report({"INFO"}, f"reference image written to {self._out}")
        if context.window is not None:
            # Shown once this operator has ended: a window opened from inside a modal
            # operator's step left the operator listed as running until that window closed.
            window = context.window
            bpy.app.timers.register(lambda: _show_later(window, datablock), first_interval=0.0)
        return {"FINISHED"}


def image_datablock(rgb: np.ndarray):
    """The render as the image datablock IMAGE_NAME (float, linear, as a render result is)."""
    h, w = rgb.shape[:2]
    image = bpy.data.images.get(IMAGE_NAME)
    if image is None or tuple(image.size) != (w, h):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(IMAGE_NAME, w, h, alpha=False, float_buffer=True)
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = rgb[::-1]                 # Blender's rows run bottom to top
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    return image


def _show_later(window, image):
    """show_image from a timer (no window in its context: the operator's is given back)."""
    if window in bpy.context.window_manager.windows[:]:
        with bpy.context.temp_override(window=window):
            show_image(bpy.context, image)
    return None


def show_image(context, image) -> bool:
    """The image in an Image Editor: one already open, else the render view F12 opens
    (Blender's preference: a new window by default). False where none could be shown."""
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = image
                return True
    if context.window is None:
        return False
    try:
        bpy.ops.render.view_show("INVOKE_DEFAULT")
    except RuntimeError:
        return False
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = image
                return True
    return False
