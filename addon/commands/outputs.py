"""Writing results: images, and the checks that an output names no input and can be written."""
from __future__ import annotations

import os

import bpy
import numpy as np

from ..scene import study
from ..core import imageio
from ..core import safe_write
from ..core import vdb

IMAGE_SUFFIXES = (".png", ".npy", ".dcm")


def write_image(image: np.ndarray, path: str, description: str = "PET/CT Fusion render", patient=None):
    """PNG (8-bit sRGB), NPY (linear floats) or a DICOM Secondary Capture (8-bit sRGB; the
    patient module only where `patient` carries it) by the name's suffix, verified and
    renamed into place (core/safe_write.py)."""
    if path.lower().endswith(".dcm"):
        from ..core.dicom_capture import write_secondary_capture
        write_secondary_capture(image, path, description, patient)
    elif path.lower().endswith(".npy"):
        with safe_write.replacing(path, safe_write.check_npy, "image") as tmp:
            with open(tmp, "wb") as f:
                np.save(f, np.asarray(image, np.float32))
                f.flush()
                os.fsync(f.fileno())
    else:
        imageio.write_png(image, path)


def study_inputs(obj) -> list[str]:
    """The files a study reads (its VDB): no command may write over them, but in place."""
    return [bpy.path.abspath(obj.data.filepath)] if obj.data.filepath else []


def check_study_outputs(out_blend: str, inputs=(), in_place: bool = False) -> tuple[str, str]:
    """A study's .blend and its sibling VDB: the .blend name must end in .blend and be no
    input; the VDB beside it may replace only a VDB this project wrote (and, but in place,
    no input)."""
    out_blend = safe_write.check_output(out_blend, (".blend",), () if in_place else inputs)
    vdb_path = study.vdb_path_for(out_blend)
    safe_write.check_sibling(vdb_path, vdb.is_project_vdb, "study's VDB", () if in_place else inputs)
    return out_blend, vdb_path
