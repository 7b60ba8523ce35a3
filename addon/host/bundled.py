"""Blender-side helpers for modules Blender bundles (openvdb, OpenImageIO).

Official Blender builds bundle both. Linux distributions' builds (Debian, Ubuntu, Fedora,
Arch) run Blender on the system Python and bundle neither: the user installs them from
the distribution. Without them the extension says so once, in the panel and as the error
of every command that needs them, and keeps working where it can.
"""
import contextlib
import importlib
import os
import sys

from ..core.errors import InputError

# What each module is for, and how a distribution's user gets it.
BUNDLED_MODULES = {
    "openvdb": ("reading and writing the study's VDB grids", "python3-openvdb"),
    "OpenImageIO": ("reading and writing images (PNG, EXR, TIFF)", "python3-openimageio"),
}
_missing: list | None = None


def ensure_bundled_modules(*required: str):
    """Make Blender's bundled openvdb and OpenImageIO importable (bpy module and app);
    raise InputError naming what is missing among `required` and how to install it."""
    import bpy
    expose = getattr(bpy.utils, "expose_bundled_modules", None)
    if expose is not None:
        expose()
    lacking = [name for name in required if name in missing_modules()]
    if lacking:
        raise InputError(missing_message(lacking))


def missing_modules() -> list:
    """The bundled modules this Blender cannot import (checked once per session)."""
    global _missing
    if _missing is None:
        import bpy
        expose = getattr(bpy.utils, "expose_bundled_modules", None)
        if expose is not None:
            expose()
        _missing = []
        for name in BUNDLED_MODULES:
            try:
                importlib.import_module(name)
            except ImportError:
                _missing.append(name)
    return _missing


def recheck_modules():
    """Forget the check (after the user installed a module, and in tests)."""
    global _missing
    _missing = None


def missing_message(names) -> str:
    """One line: what is missing, what for, and how to get it."""
    what = "; ".join(f"{n} ({BUNDLED_MODULES[n][0]})" for n in names)
    packages = " ".join(BUNDLED_MODULES[n][1] for n in names)
    return (f"this Blender lacks the Python module(s) {what}: official builds from blender.org "
            f"include them; on Debian/Ubuntu/Fedora install {packages} for the Python Blender runs on")


@contextlib.contextmanager
def quiet_stdout():
    """Silence Blender's C-level progress prints (render "Fra:" lines) on stdout."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


READER_IMAGE = "PETCT Render Reader"


def read_image_linear(path):
    """Float RGB (height, width, 3), row 0 on top, as stored (a render's EXR: scene
    linear), read by Blender's own image code (no Python module needed). One image
    datablock is kept and reloaded for every read: removing a datablock makes Blender
    rebuild the scene's relations, and Cycles' persistent data then prepares its volumes
    again on the next frame (11 s a frame on the IBSI study, measured)."""
    import bpy
    import numpy as np
    image = bpy.data.images.get(READER_IMAGE)
    try:
        if image is None:
            image = bpy.data.images.load(path, check_existing=False)
            image.name = READER_IMAGE
        else:
            image.filepath = path
            image.reload()
    except RuntimeError as e:
        raise OSError(f"cannot read {path}: {e}") from None
    w, h = image.size
    if not w or not h:
        raise OSError(f"cannot read {path}: not an image Blender can load")
    px = np.empty(w * h * image.channels, np.float32)
    image.pixels.foreach_get(px)
    return px.reshape(h, w, image.channels)[::-1, :, :3].astype(np.float64)
