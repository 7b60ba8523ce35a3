"""Blender-side helpers for modules Blender bundles (openvdb, OpenImageIO)."""
import contextlib
import os
import sys


def ensure_bundled_modules():
    """Make Blender's bundled openvdb and OpenImageIO importable (bpy module and app)."""
    import bpy
    expose = getattr(bpy.utils, "expose_bundled_modules", None)
    if expose is not None:
        expose()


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


def read_image_linear(path):
    """Float RGB (height, width, 3), row 0 on top, as stored (EXR: scene linear)."""
    ensure_bundled_modules()
    import numpy as np
    import OpenImageIO as oiio
    buf = oiio.ImageBuf(path)
    if buf.has_error:
        raise OSError(f"cannot read {path}: {buf.geterror()}")
    px = np.asarray(buf.get_pixels(oiio.FLOAT))
    return px[..., :3].astype(np.float64)


def write_png(linear_rgb, path):
    """Encode linear RGB with the sRGB curve (Standard view) and write an 8-bit PNG atomically."""
    ensure_bundled_modules()
    import numpy as np
    import OpenImageIO as oiio
    from .core.imageio import srgb_encode
    data = np.ascontiguousarray((srgb_encode(linear_rgb) * 255.0 + 0.5).astype(np.uint8))
    h, w = data.shape[:2]
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".part.png"
    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise OSError(f"cannot write {path}: {oiio.geterror()}")
    out.open(tmp, oiio.ImageSpec(w, h, 3, oiio.UINT8))
    out.write_image(data)
    out.close()
    os.replace(tmp, path)
