"""Each modality's value histogram with its spike over it, as a Blender image that follows
the TF (core/histogram.py draws it). petct.show_histogram creates the image; from then on
every spike or window edit redraws it from cached counts (no pass over the volume)."""
import bpy
import numpy as np
from bpy.props import EnumProperty

from ..core.modality import enum_items as _modality_items

from ..host import caches
from ..core import histogram
from ..core.errors import InputError
from ..scene.study import require_grid, study_grids
from ..scene.study import is_study

HEIGHT = 96
_counts = caches.cache("histogram counts")   # (grid, file) -> the log value histogram


def image_name(modality: str) -> str:
    return f"PETCT {modality.upper()} Histogram"


def _histogram_of(obj, modality):
    key = (obj.name, bpy.path.abspath(obj.data.filepath), modality)
    if key not in _counts:
        g = require_grid(study_grids(obj), modality)
        _counts[key] = histogram.value_histogram(g.sanitized(), g.empty_below)
    return _counts[key]


def draw(obj, modality: str, create: bool = False):
    """Redraw the modality's histogram image (create it when asked); returns it or None."""
    image = bpy.data.images.get(image_name(modality))
    if image is None and not create:
        return None
    h = _histogram_of(obj, modality)
    style = getattr(obj.petct, modality)
    rgba = histogram.histogram_image(h, style.to_style().spike, (style.window_lo, style.window_hi), HEIGHT)
    if image is None or tuple(image.size) != (rgba.shape[1], rgba.shape[0]):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(image_name(modality), rgba.shape[1], rgba.shape[0], alpha=True,
                                    float_buffer=True)
    image.pixels.foreach_set(np.ascontiguousarray(rgba, np.float32).ravel())
    image.update()
    try:   # the panel shows the image through its preview icon
        image.preview_ensure().reload()
    except (AttributeError, RuntimeError):
        pass
    return image


def redraw_if_shown(obj, modality: str):
    """From the property update callbacks: refresh the modality's image if the user opened it."""
    if obj is None or not getattr(obj, "petct", None) or not obj.petct.is_study:
        return
    try:
        draw(obj, modality)
    except (InputError, OSError):
        pass


class PETCT_OT_show_histogram(bpy.types.Operator):
    """Show the modality's value histogram with the spike drawn over it (follows every TF edit)"""
    bl_idname = "petct.show_histogram"
    bl_label = "Histogram"
    bl_options = {"REGISTER"}

    modality: EnumProperty(name="Modality", default="ct", items=_modality_items())

    @classmethod
    def poll(cls, context):
        return is_study(context.active_object)

    def execute(self, context):
        try:
            draw(context.active_object, self.modality, create=True)
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return {"FINISHED"}


HISTOGRAM_CLASSES = (PETCT_OT_show_histogram,)
