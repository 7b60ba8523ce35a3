"""PET/CT Fusion: a Blender extension for fused PET/CT volume rendering.

This file only registers and unregisters; everything else lives in addon/, operators/
and nodes/ (see README.md). Importing the package needs no bpy.
"""

_registered = False


def register():
    global _registered
    from .addon import registration
    registration.register()
    _registered = True
    _unregister_at_exit_in_module_mode()


def unregister():
    global _registered
    from .addon import registration
    registration.unregister()
    _registered = False


def is_registered() -> bool:
    return _registered


def _unregister_at_exit_in_module_mode():
    """With bpy as a Python module, Blender 4.5 crashes at exit if property groups are
    still registered; the application unregisters add-ons itself."""
    import atexit
    import bpy
    if getattr(bpy.app, "module", False):
        atexit.unregister(_unregister_if_registered)
        atexit.register(_unregister_if_registered)


def _unregister_if_registered():
    if _registered:
        unregister()
