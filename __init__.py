"""PET/CT Fusion: a Blender extension for fused PET/CT volume rendering.

This file only registers and unregisters; everything else lives in addon/, operators/
and nodes/ (see README.md). Importing the package needs no bpy.
"""

def register():
    from .addon import cli, registration
    registration.register(cli_command=cli.blender_cli_command)


def unregister():
    from .addon import registration
    registration.unregister()


def is_registered() -> bool:
    import sys
    registration = sys.modules.get(__name__ + ".addon.registration")   # never imported: never registered
    return registration is not None and registration.is_registered()
