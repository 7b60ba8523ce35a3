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


def unregister():
    global _registered
    from .addon import registration
    registration.unregister()
    _registered = False


def is_registered() -> bool:
    return _registered
