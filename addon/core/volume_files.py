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


TIFF_SUFFIXES = (".tif", ".tiff")


def _natural_key(name: str):
    import re
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def tiff_files(path: str) -> list[str]:
    """The TIFF slices at path: one (multi-page) file, or a folder's .tif/.tiff files in
    natural name order (slice2 before slice10): TIFF carries no slice positions."""
    import os
    if os.path.isfile(path):
        return [path]
    names = sorted((f for f in os.listdir(path) if f.lower().endswith(TIFF_SUFFIXES)), key=_natural_key)
    return [os.path.join(path, f) for f in names]


def is_tiff_source(path: str) -> bool:
    import os
    if os.path.isfile(path):
        return path.lower().endswith(TIFF_SUFFIXES)
    return os.path.isdir(path) and bool(tiff_files(path)) and not any(
        not f.lower().endswith(TIFF_SUFFIXES) and not f.startswith(".") for f in os.listdir(path)
        if os.path.isfile(os.path.join(path, f)))


def load_tiff_stack(path: str, modality: str, spacing_mm) -> tuple[Grid, list[str]]:
    """A TIFF stack read with OpenImageIO (bundled with Blender; the caller makes it
    importable). The user gives the voxel spacing (x, y, slice) in mm; the stack is placed
    axis-aligned with its first voxel at the origin, rows running posterior (+y)."""
    try:
        import OpenImageIO as oiio
    except ImportError:
        raise InputError("TIFF stacks need OpenImageIO (bundled with Blender)") from None
    if spacing_mm is None:
        raise InputError("a TIFF stack has no geometry: give the voxel spacing (--spacing X Y Z, in mm)")
    spacing = np.asarray(spacing_mm, float)
    if spacing.shape != (3,) or not (np.isfinite(spacing).all() and (spacing > 0).all()):
        raise InputError(f"spacing must be three positive numbers (mm), got {spacing_mm}")
    files = tiff_files(path)
    if not files:
        raise InputError(f"no TIFF files in {path}")
    planes = []
    for f in files:
        inp = oiio.ImageInput.open(f)
        if inp is None:
            raise InputError(f"cannot read TIFF {f}: {oiio.geterror()}")
        try:
            sub = 0
            while inp.seek_subimage(sub, 0):
                px = inp.read_image(format=oiio.FLOAT)
                if px is None:
                    raise InputError(f"cannot read the pixels of {f}: {inp.geterror()}")
                px = np.asarray(px)
                if px.ndim == 3 and px.shape[2] > 1:
                    raise InputError(f"{f} has {px.shape[2]} channels; a TIFF slice must be grayscale")
                planes.append(px.reshape(px.shape[0], px.shape[1]))
                sub += 1
        finally:
            inp.close()
    if len({p.shape for p in planes}) != 1:
        raise InputError(f"TIFF slices differ in size: {sorted({p.shape for p in planes})}")
    # OIIO reads integer formats normalised to [0, 1] as FLOAT; read the native values back.
    values = np.stack([p.T for p in planes], axis=2)
    native = _tiff_native_scale(files[0])
    values = values * native
    a = np.diag([*spacing, 1.0])
    notes = [f"{modality}: TIFF stack {values.shape[0]}x{values.shape[1]}x{values.shape[2]}, "
             f"spacing {spacing.tolist()} mm as given; no patient position or orientation in TIFF"]
    if modality == "PT":
        notes.append("PET units: TIFF carries none; values taken as SUVbw")
    return _grid(values, a, modality, {"source_format": "TIFF"}), notes


def _tiff_native_scale(path: str) -> float:
    """Factor from OIIO's normalised float back to the stored integer values."""
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(path)
    fmt = inp.spec().format
    inp.close()
    scales = {oiio.UINT8: 255.0, oiio.INT8: 127.0, oiio.UINT16: 65535.0, oiio.INT16: 32767.0,
              oiio.UINT32: 4294967295.0, oiio.INT32: 2147483647.0}
    for kind, scale in scales.items():
        if fmt == oiio.TypeDesc(kind):
            return scale
    return 1.0
