"""NIfTI (nibabel) and NRRD (pynrrd) volumes to Grids in LPS metres.

NIfTI is RAS: x and y are negated to reach LPS (SPEC 1). nibabel chooses the sform when
its code is set, else the qform, and applies scl_slope/scl_inter. NRRD gives its space
directions and origin; a NRRD without anatomical space is taken as LPS and said so.
Neither format carries PET units: PET values are taken as SUVbw, and the user is told.
"""
from __future__ import annotations

import numpy as np

from . import limits
from .errors import InputError
from .grid import DEFAULT_BACKGROUND, DEFAULT_EMPTY_BELOW, Grid

RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
from .modality import BY_KEY, PET

UNITS = {key: m.units for key, m in BY_KEY.items()}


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
    limits.require_regular_file(path, "NIfTI")
    try:
        img = nib.load(path)
    except Exception as e:  # nibabel raises many kinds for broken files
        raise InputError(f"cannot read NIfTI {path}: {e}") from None
    shape = img.shape
    if len(shape) < 3 or any(n < 1 for n in shape[:3]):
        raise InputError(f"NIfTI {path} is not a 3D volume (shape {shape})")
    if len(shape) > 3 and int(np.prod(shape[3:])) != 1:
        raise InputError(f"NIfTI {path} has {int(np.prod(shape[3:]))} volumes; import one 3D volume")
    limits.check_allocation(shape[:3], f"NIfTI {limits.printable(path)}")
    if not path.lower().endswith(".gz"):   # compressed data are read to the declared size only
        declared = int(img.header["vox_offset"]) + int(np.prod(shape)) * img.get_data_dtype().itemsize
        limits.check_file_holds(path, declared, "NIfTI")
    try:
        values = np.asarray(img.dataobj, dtype=np.float32).reshape(shape[:3])
    except Exception as e:
        raise InputError(f"cannot read the voxels of {path}: {e}") from None
    form = "sform" if int(img.header["sform_code"]) > 0 else "qform"
    notes = [f"{BY_KEY[modality].label}: NIfTI {shape[0]}x{shape[1]}x{shape[2]}, geometry from the {form}"]
    if modality == PET.key:
        notes.append("PET units: NIfTI carries none; values taken as SUVbw")
    grid = _grid(values, RAS_TO_LPS @ img.affine, modality, {"source_format": "NIfTI", "affine_form": form})
    if grid.metadata.get("non_finite_voxels"):
        notes.append(f"{BY_KEY[modality].label}: {grid.metadata['non_finite_voxels']} NaN/infinite voxels treated as empty")
    return grid, notes


NRRD_TYPES = {"short": "i2", "int16": "i2", "signed short": "i2", "ushort": "u2", "unsigned short": "u2",
              "uint16": "u2", "uchar": "u1", "unsigned char": "u1", "uint8": "u1", "char": "i1",
              "signed char": "i1", "int8": "i1", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
              "float": "f4", "double": "f8"}


MAX_LIST_FILES = 100_000      # a NRRD file list longer than this is not a scan
MAX_FIELD_WIDTH = 16          # '%0300000000d' would build a 300 MB name per file


def _nrrd_dtype(header) -> np.dtype:
    kind = str(header.get("type", "")).lower()
    if kind not in NRRD_TYPES:
        raise InputError(f"NRRD type '{kind}' is not supported")
    endian = "<" if str(header.get("endian", "little")).lower() == "little" else ">"
    return np.dtype(endian + NRRD_TYPES[kind])


def _detached_file_list(header, folder, total: int):
    """Files of a detached NRRD written as 'format min max step' (pynrrd reads only one
    file), checked before any name is made: a bounded count that divides the voxels, a
    short field width."""
    import os
    import re
    spec = str(header.get("data file", header.get("datafile", "")))
    parts = spec.split()
    if not (len(parts) >= 3 and "%" in parts[0]):
        return None
    fields = re.findall(r"%0?(\d*)d", parts[0])
    if len(fields) != 1 or parts[0].count("%") != 1:
        raise InputError("a NRRD data file list needs a name with exactly one %d field")
    if fields[0] and int(fields[0]) > MAX_FIELD_WIDTH:
        raise InputError(f"a NRRD data file list's field width {fields[0]} is implausible")
    try:
        lo, hi = int(parts[1]), int(parts[2])
        step = int(parts[3]) if len(parts) > 3 else 1
    except ValueError:
        raise InputError(f"a NRRD data file list's range is not numbers: {limits.printable(spec)}") from None
    if step == 0 or (hi - lo) * step < 0:
        raise InputError(f"a NRRD data file list's range never ends: {limits.printable(spec)}")
    count = (hi - lo) // step + 1
    if count > MAX_LIST_FILES or count > total or total % count:
        raise InputError(f"a NRRD data file list of {count} files does not fit the {total} voxels its "
                         "sizes declare")
    return [os.path.join(folder, parts[0] % i) for i in range(lo, hi + (1 if step > 0 else -1), step)]


def _read_file_list(header, files, total: int):
    if str(header.get("encoding", "raw")).lower() != "raw":
        raise InputError("a NRRD data file list is supported with raw encoding only")
    dtype = _nrrd_dtype(header)
    sizes = [int(n) for n in header["sizes"]]
    per_file = total // len(files)
    chunks = []
    for f in files:
        limits.check_file_holds(f, per_file * dtype.itemsize, "NRRD data file")
        with open(f, "rb") as fh:   # the data sit at the file's end (a raw file may carry a header)
            fh.seek(-per_file * dtype.itemsize, 2)
            chunks.append(np.frombuffer(fh.read(per_file * dtype.itemsize), dtype))
    # NRRD's first axis varies fastest: Fortran order gives data[i, j, k].
    return np.concatenate(chunks).reshape(sizes, order="F")


def _bounded_decompress(fh, encoding: str, want: int) -> bytes:
    """At most `want` bytes of a gzip or bzip2 stream: a small file cannot expand past
    what its header declares (a decompression bomb)."""
    import bz2
    import zlib
    out = bytearray()
    if encoding in ("gzip", "gz"):
        d = zlib.decompressobj(zlib.MAX_WBITS | 32)   # gzip or zlib header
        pending = b""
        while len(out) < want and not d.eof:
            if not pending:
                pending = fh.read(1 << 20)
                if not pending:
                    break
            out += d.decompress(pending, want - len(out))
            pending = d.unconsumed_tail
    else:
        d = bz2.BZ2Decompressor()
        while len(out) < want and not d.eof:
            data = b""
            if d.needs_input:
                data = fh.read(1 << 20)
                if not data:
                    break
            out += d.decompress(data, want - len(out))
    return bytes(out)


def _nrrd_values(path: str, header, allow_outside_data: bool = False):
    """The voxels of a NRRD whose header is read: every declared size checked against the
    memory budget and the file, detached data only from the header's folder."""
    import os
    import nrrd
    sizes = [int(n) for n in header["sizes"]]
    if any(n < 1 for n in sizes):
        raise InputError(f"NRRD {limits.printable(path)} declares sizes {sizes}")
    total = limits.check_allocation(sizes, f"NRRD {limits.printable(path)}")
    folder = os.path.dirname(os.path.abspath(path))
    files = _detached_file_list(header, folder, total)
    if files:
        for f in files:
            limits.require_inside(f, folder, "NRRD data file", allow_outside_data)
            limits.require_regular_file(f, "NRRD data file")
        return _read_file_list(header, files, total)
    encoding = str(header.get("encoding", "raw")).lower()
    data_file = header.get("data file", header.get("datafile"))
    source = path
    if data_file is not None and str(data_file).upper() != "LIST":
        source = str(data_file) if os.path.isabs(str(data_file)) else os.path.join(folder, str(data_file))
        limits.require_inside(source, folder, "NRRD data file", allow_outside_data)
        limits.require_regular_file(source, "NRRD data file")
    elif data_file is not None:
        raise InputError("a NRRD 'data file: LIST' is not supported; use a 'format min max step' list")
    if encoding not in ("raw", "gzip", "gz", "bzip2", "bz2"):
        return nrrd.read(path)[0]   # text encodings: no larger than the file itself
    dtype = _nrrd_dtype(header)
    nbytes = total * dtype.itemsize
    line_skip = int(header.get("line skip", header.get("lineskip", 0)))
    byte_skip = int(header.get("byte skip", header.get("byteskip", 0)))
    if line_skip < 0 or byte_skip < -1:
        raise InputError(f"NRRD {limits.printable(path)}: line skip {line_skip} / byte skip {byte_skip}")
    with open(source, "rb") as fh:
        if source == path:
            nrrd.read_header(fh)   # leaves the file at the data
        for _ in range(line_skip):
            fh.readline(1 << 16)
        if encoding == "raw":
            if byte_skip == -1:
                limits.check_file_holds(source, nbytes, "NRRD data")
                fh.seek(-nbytes, 2)
            else:
                fh.seek(byte_skip, 1)
            raw = fh.read(nbytes)
        else:
            skip = max(0, byte_skip)
            raw = _bounded_decompress(fh, encoding, skip + nbytes)[skip:]
    if len(raw) < nbytes:
        raise InputError(f"NRRD {limits.printable(path)}: the data hold {len(raw)} bytes, the header "
                         f"declares {nbytes}: truncated, or the header is wrong")
    # NRRD's first axis varies fastest: Fortran order gives data[i, j, k].
    return np.frombuffer(raw, dtype).reshape(sizes, order="F")


def load_nrrd(path: str, modality: str, allow_outside_data: bool = False) -> tuple[Grid, list[str]]:
    import nrrd
    limits.require_regular_file(path, "NRRD")
    try:
        header = nrrd.read_header(path)
    except Exception as e:
        raise InputError(f"cannot read NRRD {limits.printable(path)}: {limits.printable(e)}") from None
    try:
        data = _nrrd_values(path, header, allow_outside_data)
    except (InputError, MemoryError):
        raise
    except Exception as e:
        raise InputError(f"cannot read NRRD {limits.printable(path)}: {limits.printable(e)}") from None
    if data.ndim != 3:
        raise InputError(f"NRRD {path} is not a 3D volume (shape {data.shape})")
    notes = [f"{BY_KEY[modality].label}: NRRD {data.shape[0]}x{data.shape[1]}x{data.shape[2]}"]
    space = str(header.get("space", "")).lower()
    if "space directions" in header:
        dirs = np.asarray(header["space directions"], float)
    elif "spacings" in header:
        dirs = np.diag(np.asarray(header["spacings"], float))
    else:
        dirs = np.eye(3)
        notes.append(f"{BY_KEY[modality].label}: NRRD gives no spacing; 1 mm voxels assumed")
    origin = np.asarray(header.get("space origin", np.zeros(3)), float)
    a = np.eye(4)
    a[:3, :3] = dirs.T  # NRRD lists one direction vector per axis
    a[:3, 3] = origin
    if space in ("right-anterior-superior", "ras"):
        a = RAS_TO_LPS @ a
    elif space not in ("left-posterior-superior", "lps"):
        notes.append(f"{BY_KEY[modality].label}: NRRD space '{space or 'none'}' has no patient orientation; taken as LPS")
    if modality == PET.key:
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
        limits.require_regular_file(f, "TIFF")
        inp = oiio.ImageInput.open(f)
        if inp is not None and not planes:   # the first slice's size for the whole stack
            spec = inp.spec()
            limits.check_allocation((spec.width, spec.height, len(files)), f"TIFF stack {limits.printable(path)}")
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
    notes = [f"{BY_KEY[modality].label}: TIFF stack {values.shape[0]}x{values.shape[1]}x{values.shape[2]}, "
             f"spacing {spacing.tolist()} mm as given; no patient position or orientation in TIFF"]
    if modality == PET.key:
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
