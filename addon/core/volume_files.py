"""NIfTI (nibabel) and NRRD (pynrrd) volumes to Grids in LPS metres.

NIfTI is RAS: x and y are negated to reach LPS (SPEC 1). nibabel chooses the sform when
its code is set, else the qform, and applies scl_slope/scl_inter. NRRD gives its space
directions and origin; a NRRD without anatomical space is taken as LPS and said so.
Neither format carries PET units: PET values are taken as SUVbw, and the user is told.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .grid import DEFAULT_BACKGROUND, DEFAULT_EMPTY_BELOW, Grid

RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
MAX_VOXELS = 2_000_000_000  # a header claiming more is broken, not a scan
UNITS = {"CT": "HU", "PT": "SUVbw"}


def _grid(values, affine_mm_lps, modality, meta) -> Grid:
    if not np.isfinite(affine_mm_lps).all():
        raise InputError("the volume's affine holds NaN or infinity")
    a = affine_mm_lps.copy()
    a[:3, :] *= 1e-3
    values = np.asarray(values, np.float32)
    bad = int((~np.isfinite(values)).sum())
    if bad:
        meta["non_finite_voxels"] = bad
    return Grid(values, a, modality, UNITS[modality], DEFAULT_BACKGROUND[modality],
                DEFAULT_EMPTY_BELOW[modality], meta)


def load_nifti(path: str, modality: str) -> tuple[Grid, list[str]]:
    import nibabel as nib
    try:
        img = nib.load(path)
    except Exception as e:  # nibabel raises many kinds for broken files
        raise InputError(f"cannot read NIfTI {path}: {e}") from None
    shape = img.shape
    if len(shape) < 3 or any(n < 1 for n in shape[:3]):
        raise InputError(f"NIfTI {path} is not a 3D volume (shape {shape})")
    if len(shape) > 3 and int(np.prod(shape[3:])) != 1:
        raise InputError(f"NIfTI {path} has {int(np.prod(shape[3:]))} volumes; import one 3D volume")
    if int(np.prod(shape[:3])) > MAX_VOXELS:
        raise InputError(f"NIfTI {path} claims {shape[:3]} voxels: too large to be a scan")
    try:
        values = np.asarray(img.dataobj, dtype=np.float32).reshape(shape[:3])
    except Exception as e:
        raise InputError(f"cannot read the voxels of {path}: {e}") from None
    form = "sform" if int(img.header["sform_code"]) > 0 else "qform"
    notes = [f"{modality}: NIfTI {shape[0]}x{shape[1]}x{shape[2]}, geometry from the {form}"]
    if modality == "PT":
        notes.append("PET units: NIfTI carries none; values taken as SUVbw")
    grid = _grid(values, RAS_TO_LPS @ img.affine, modality, {"source_format": "NIfTI", "affine_form": form})
    if grid.metadata.get("non_finite_voxels"):
        notes.append(f"{modality}: {grid.metadata['non_finite_voxels']} NaN/infinite voxels treated as empty")
    return grid, notes


NRRD_TYPES = {"short": "i2", "int16": "i2", "signed short": "i2", "ushort": "u2", "unsigned short": "u2",
              "uint16": "u2", "uchar": "u1", "unsigned char": "u1", "uint8": "u1", "char": "i1",
              "signed char": "i1", "int8": "i1", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "double": "f8"}


def _detached_file_list(header, folder):
    """Files of a detached NRRD written as 'format min max step' (pynrrd reads only one file)."""
    import os
    spec = str(header.get("data file", ""))
    parts = spec.split()
    if len(parts) >= 3 and "%" in parts[0]:
        lo, hi = int(parts[1]), int(parts[2])
        step = int(parts[3]) if len(parts) > 3 else 1
        return [os.path.join(folder, parts[0] % i) for i in range(lo, hi + (1 if step > 0 else -1), step)]
    return None


def _read_file_list(header, files):
    kind = str(header.get("type", "")).lower()
    if kind not in NRRD_TYPES:
        raise InputError(f"NRRD type '{kind}' is not supported")
    if str(header.get("encoding", "raw")).lower() != "raw":
        raise InputError("a NRRD data file list is supported with raw encoding only")
    endian = "<" if str(header.get("endian", "little")).lower() == "little" else ">"
    dtype = np.dtype(endian + NRRD_TYPES[kind])
    sizes = [int(n) for n in header["sizes"]]
    per_file = int(np.prod(sizes)) // len(files)
    chunks = []
    for f in files:
        try:
            chunk = np.fromfile(f, dtype=dtype)
        except OSError as e:
            raise InputError(f"cannot read NRRD data file {f}: {e}") from None
        if chunk.size < per_file:
            raise InputError(f"NRRD data file {f} is truncated ({chunk.size} of {per_file} values)")
        chunks.append(chunk[-per_file:])  # a raw file may carry a header before the data
    # NRRD's first axis varies fastest: Fortran order gives data[i, j, k].
    return np.concatenate(chunks).reshape(sizes, order="F")


def load_nrrd(path: str, modality: str) -> tuple[Grid, list[str]]:
    import os
    import nrrd
    try:
        header = nrrd.read_header(path)
        files = _detached_file_list(header, os.path.dirname(os.path.abspath(path)))
        data = _read_file_list(header, files) if files else nrrd.read(path)[0]
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"cannot read NRRD {path}: {e}") from None
    if data.ndim != 3:
        raise InputError(f"NRRD {path} is not a 3D volume (shape {data.shape})")
    notes = [f"{modality}: NRRD {data.shape[0]}x{data.shape[1]}x{data.shape[2]}"]
    space = str(header.get("space", "")).lower()
    if "space directions" in header:
        dirs = np.asarray(header["space directions"], float)
    elif "spacings" in header:
        dirs = np.diag(np.asarray(header["spacings"], float))
    else:
        dirs = np.eye(3)
        notes.append(f"{modality}: NRRD gives no spacing; 1 mm voxels assumed")
    origin = np.asarray(header.get("space origin", np.zeros(3)), float)
    a = np.eye(4)
    a[:3, :3] = dirs.T  # NRRD lists one direction vector per axis
    a[:3, 3] = origin
    if space in ("right-anterior-superior", "ras"):
        a = RAS_TO_LPS @ a
    elif space not in ("left-posterior-superior", "lps"):
        notes.append(f"{modality}: NRRD space '{space or 'none'}' has no patient orientation; taken as LPS")
    if modality == "PT":
        notes.append("PET units: NRRD carries none; values taken as SUVbw")
    return _grid(data, a, modality, {"source_format": "NRRD"}), notes
