"""Register and unregister every class, property and CLI command; leave nothing behind."""
import bpy

from . import preview, properties
from ..operators import OPERATOR_CLASSES
from .histogram_ui import HISTOGRAM_CLASSES
from .panel import PANEL_CLASSES
from .presets_ui import PRESET_CLASSES

CLASSES = (*properties.CLASSES, *OPERATOR_CLASSES, *PRESET_CLASSES, *HISTOGRAM_CLASSES, *PANEL_CLASSES)
_cli_handle = None


def register():
    global _cli_handle
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_props()
    preview.register()
    register_cli = getattr(bpy.utils, "register_cli_command", None)
    if register_cli is not None:
        from .cli import blender_cli_command
        _cli_handle = register_cli("petct", blender_cli_command)


def unregister():
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    preview.unregister()
    from .histogram_ui import clear_cache
    clear_cache()
    properties.unregister_props()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
