"""Read DICOM image series into Grids with patient geometry and units (pydicom).

Slices are sorted by their position along the slice normal, never by file name or
InstanceNumber; spacing comes from the positions. Pixel values get each slice's own
RescaleSlope/Intercept. CT ends in HU, PET in SUVbw where the headers allow (see suv.py).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np

from . import limits
from .errors import InputError
from .grid import DEFAULT_BACKGROUND, Grid, empty_volume, transpose_into
from .dicom_pixels import FrameReader
from .modality import BY_CODE, CT, PET, key_of_code
from .suv import header_from_dataset, suv_factor

NON_IMAGE_MODALITIES = {"RTSTRUCT", "SEG", "SR", "RTPLAN", "RTDOSE", "PR", "KO", "REG", "DOC"}
IMAGE_KEYWORDS = ("Rows", "Columns", "ImagePositionPatient")
UNEVEN_TOLERANCE = 0.1  # a slice may sit this fraction of a step off the uniform grid


@dataclass
class SeriesInfo:
    uid_hash: str           # never the UID itself in logs: a short hash
    series_uid: str
    modality: str
    number: str             # SeriesNumber (never SeriesDescription: it can hold patient data)
    paths: list[str] = field(default_factory=list)
    headers: list = field(default_factory=list, repr=False)  # parallel to paths, no pixel data
    rows: int = 0
    columns: int = 0

    def summary(self) -> str:
        number = f" #{self.number}" if self.number else ""
        return f"{self.modality}{number} {len(self.paths)} slices {self.columns}x{self.rows} [{self.uid_hash}]"


def _series_number(ds) -> str:
    """SeriesNumber as digits only (an integer string: no room for a name or an ID)."""
    try:
        return str(int(str(getattr(ds, "SeriesNumber", "") or "").strip()))
    except ValueError:
        return ""


# In a grid's metadata while an import compares its series, never written (core/vdb.py skips
# keys beginning with "_"): a hash of the patient's ID and name, a short one of which would
# be as good as the ID itself in a file.
PATIENT_KEY = "_patient"


def _patient_hash(ds) -> str:
    who = "\x00".join(str(getattr(ds, k, "") or "").strip() for k in ("PatientID", "PatientName"))
    return hashlib.sha256(who.encode()).hexdigest() if who.strip("\x00") else ""


def short_hash(uid: str) -> str:
    return hashlib.sha256(uid.encode()).hexdigest()[:12]


@dataclass
class FolderScan:
    """What a folder holds: its image series, the segmentation objects (RTSTRUCT, SEG) with
    the series each refers to (a hash), the files skipped and why, how far the search went
    and, where a limit (core/limits.WalkLimits) stopped it, which one."""
    path: str
    series: list = field(default_factory=list)
    segmentations: list = field(default_factory=list)    # (path, "RTSTRUCT" | "SEG", referenced series hash)
    skipped: list = field(default_factory=list)
    files: int = 0
    folders: int = 0
    hidden: int = 0
    stopped: str | None = None

    def summary(self) -> str:
        """One line: what was found and what was skipped (no names, no patient data)."""
        found = ", ".join(s.summary() for s in self.series) or "no image series"
        segs = f"; {len(self.segmentations)} segmentation(s)" if self.segmentations else ""
        skipped = f"; skipped {len(self.skipped)} file(s)" if self.skipped else ""
        hidden = f" and {self.hidden} hidden entries" if self.hidden else ""
        stopped = f"; stopped at the limit of {self.stopped}" if self.stopped else ""
        return (f"searched {self.files} file(s) in {self.folders} folder(s){hidden}: {found}{segs}"
                f"{skipped}{stopped}")

    def require_complete(self):
        """Refuse a search a limit stopped: a series may lie half in what was not read."""
        if self.stopped:
            raise InputError(f"the search of {limits.printable(self.path)} stopped at the limit of "
                             f"{self.stopped} ({self.files} files in {self.folders} folders): choose the "
                             "folder of the study itself")


SEGMENTATION_MODALITIES = ("RTSTRUCT", "SEG")


def scan_folder(path: str, walk: "limits.WalkLimits | None" = None) -> FolderScan:
    """Group the DICOM files under path by SeriesInstanceUID, within the walk's limits."""
    import pydicom
    from pydicom.errors import InvalidDicomError
    scan = FolderScan(path)
    if not os.path.isdir(path):
        limits.require_regular_file(path, "DICOM file")
        files = iter([path])
    else:
        files = limits.walk_files(path, walk or limits.IMPORT_WALK)
    series: dict[str, SeriesInfo] = {}
    while True:
        try:
            f = next(files)
        except StopIteration as end:
            scan.folders, scan.hidden, scan.stopped = end.value or (0, 0, None)
            break
        scan.files += 1
        name = limits.printable(os.path.basename(f))
        if not limits.is_regular_file(f):   # a FIFO would block the read forever
            kind = "not a regular file" if os.path.exists(f) else "unreadable (a dangling link)"
            scan.skipped.append(f"{name}: {kind}")
            continue
        try:
            ds = pydicom.dcmread(f, stop_before_pixels=True)
        except InvalidDicomError:
            scan.skipped.append(f"{name}: not DICOM")
            continue
        except OSError as e:
            scan.skipped.append(f"{name}: unreadable ({e.strerror or type(e).__name__})")
            continue
        except Exception as e:  # noqa: BLE001 - a truncated or garbled header
            scan.skipped.append(f"{name}: broken DICOM header ({type(e).__name__})")
            continue
        modality = str(getattr(ds, "Modality", "") or "")
        if modality in SEGMENTATION_MODALITIES:
            scan.segmentations.append((f, modality, _referenced_series_hash(ds)))
            continue
        multiframe = "PerFrameFunctionalGroupsSequence" in ds
        if modality in NON_IMAGE_MODALITIES or not (multiframe or all(k in ds for k in IMAGE_KEYWORDS)):
            scan.skipped.append(f"{name}: {modality or 'non-image'} object ignored")
            continue
        uid = str(getattr(ds, "SeriesInstanceUID", "") or "no-series-uid")
        if uid not in series:
            try:
                rows, columns = int(ds.Rows), int(ds.Columns)
            except (TypeError, ValueError):
                scan.skipped.append(f"{name}: Rows/Columns are not numbers")
                continue
            series[uid] = SeriesInfo(short_hash(uid), uid, modality, _series_number(ds), rows=rows,
                                     columns=columns)
        series[uid].paths.append(f)
        series[uid].headers.append(ds)  # kept: load_series need not parse the file twice
    scan.series = list(series.values())
    if os.path.isfile(path):
        scan.folders = 0
    return scan


def _referenced_series_hash(ds) -> str:
    """The hash of the series an RTSTRUCT's contours or a SEG's frames were drawn on ("" when
    the object does not say)."""
    try:
        if "ReferencedFrameOfReferenceSequence" in ds:
            study = ds.ReferencedFrameOfReferenceSequence[0].RTReferencedStudySequence[0]
            return short_hash(str(study.RTReferencedSeriesSequence[0].SeriesInstanceUID))
        if "ReferencedSeriesSequence" in ds:
            return short_hash(str(ds.ReferencedSeriesSequence[0].SeriesInstanceUID))
    except (AttributeError, IndexError, KeyError, TypeError):
        pass
    return ""


def require_series(scan: FolderScan) -> list:
    """The scan's image series, or one line saying the folder holds none and what it holds."""
    if scan.series:
        return scan.series
    if not scan.files:
        raise InputError(f"{limits.printable(scan.path)} holds no files")
    raise InputError(f"no DICOM image series in {limits.printable(scan.path)} ({scan.summary()})")


def pick_series(series: list[SeriesInfo], modality: str) -> SeriesInfo:
    """The series of a modality with the most slices (automatic choice)."""
    cands = [s for s in series if s.modality == modality]
    if not cands:
        found = ", ".join(s.summary() for s in series) or "nothing"
        raise InputError(f"no {modality} series found (found: {found})")
    return max(cands, key=lambda s: len(s.paths))


def _window(ds) -> dict:
    """The display window the scanner stored (first value where several are given)."""
    try:
        centre, width = ds.WindowCenter, ds.WindowWidth
        centre = float(centre[0] if hasattr(centre, "__len__") and not isinstance(centre, str) else centre)
        width = float(width[0] if hasattr(width, "__len__") and not isinstance(width, str) else width)
    except (AttributeError, TypeError, ValueError, IndexError):
        return {}
    return {"window_lo": centre - width / 2, "window_hi": centre + width / 2} if width > 0 else {}


def slice_stack_geometry(positions_mm: np.ndarray, normal: np.ndarray):
    """Place sorted slice positions on the line they stack along.

    Returns (direction, offsets_mm, notes): unit stacking direction (from first to last
    position), each slice's distance along it, and what the user should know (tilt).
    Positions that drift off the slice normal are a gantry tilt: the grid keeps them
    exactly, as a sheared affine, without resampling.
    """
    span = positions_mm[-1] - positions_mm[0]
    length = float(np.linalg.norm(span))
    direction = span / length
    rel = positions_mm - positions_mm[0]
    offsets = rel @ direction
    off_line = np.linalg.norm(rel - offsets[:, None] * direction, axis=1).max()
    if off_line > 0.1:
        raise InputError(f"slice positions do not lie on one line ({off_line:.2f} mm off): "
                         "mixed series or a broken header")
    notes = []
    tilt = float(np.degrees(np.arccos(np.clip(abs(direction @ normal), 0, 1))))
    if tilt > 0.1:
        notes.append(f"gantry tilt {tilt:.1f} deg (slices stack off their normal): placed exactly "
                     "by a sheared voxel grid (the tilt itself needs no resampling)")
    return direction, offsets, notes


RESAMPLE_SLICES = 32   # new slices made at a time (from the few old slices around them)


def resample_uneven(values: np.ndarray, offsets_mm: np.ndarray):
    """Slices at uneven offsets -> a uniform stack from the first to the last slice, at a step
    no larger than the smallest original step; each new slice interpolates linearly between
    the two original slices around it. First and last slices are kept exactly.

    Each voxel column's slices are contiguous, so a run of new slices is one matrix product
    of the columns' old slices around them with the interpolation weights (two per new
    slice): 0.1 s for the 512x512x135 tilt CT, where gathering the old slices took 0.4-1.9 s
    and a slice at a time, gathering single floats across the volume, 2.4 s."""
    steps = np.diff(offsets_mm)
    n_new = int(np.ceil(offsets_mm[-1] / steps.min() - 1e-6)) + 1
    new_offsets = np.linspace(0.0, offsets_mm[-1], n_new)
    k = np.clip(np.searchsorted(offsets_mm, new_offsets, side="right") - 1, 0, len(offsets_mm) - 2)
    w = ((new_offsets - offsets_mm[k]) / steps[k]).astype(np.float32)
    out = np.empty(values.shape[:2] + (n_new,), np.float32)
    columns = np.ascontiguousarray(values).reshape(-1, values.shape[2])
    out_columns = out.reshape(-1, n_new)
    for n0 in range(0, n_new, RESAMPLE_SLICES):
        n1 = min(n0 + RESAMPLE_SLICES, n_new)
        below, first = k[n0:n1], k[n0]
        weights = np.zeros((k[n1 - 1] + 2 - first, n1 - n0), np.float32)
        new = np.arange(n1 - n0)
        weights[below - first, new] = 1 - w[n0:n1]
        weights[below + 1 - first, new] += w[n0:n1]
        np.matmul(columns[:, first:k[n1 - 1] + 2], weights, out=out_columns[:, n0:n1])
    return out, float(new_offsets[1] - new_offsets[0]) if n_new > 1 else 0.0


def _floats(ds, keyword: str, count: int, where: str) -> np.ndarray:
    value = getattr(ds, keyword, None)
    try:
        out = np.array([float(v) for v in value], float)
    except (TypeError, ValueError):
        out = None
    if out is None or out.shape != (count,) or not np.isfinite(out).all():
        raise InputError(f"{where}: {keyword} is missing or not {count} numbers")
    return out


def _rescale(ds, where: str) -> tuple[float, float]:
    try:
        slope = float(getattr(ds, "RescaleSlope", 1) if getattr(ds, "RescaleSlope", None) not in (None, "") else 1)
        intercept = float(getattr(ds, "RescaleIntercept", 0) or 0)
    except (TypeError, ValueError):
        raise InputError(f"{where}: RescaleSlope/RescaleIntercept are not numbers") from None
    if not (np.isfinite(slope) and np.isfinite(intercept)) or slope == 0:
        raise InputError(f"{where}: RescaleSlope {slope} is not usable")
    return slope, intercept


FLOAT32_MAX = float(np.finfo(np.float32).max)


def _check_rescaled_range(px, slope: float, intercept: float, where: str):
    """Rescaled values beyond float32 would become infinity, i.e. empty space: refuse, naming
    the tags, instead of an empty volume without a word. For integer pixels the type's own
    limits settle it without reading the slice (two passes over it per slice otherwise)."""
    if px.dtype.kind in "iu":
        limits_of_type = np.iinfo(px.dtype)
        ends = np.array([float(limits_of_type.min), float(limits_of_type.max)]) * slope + intercept
        if np.isfinite(ends).all() and np.abs(ends).max() <= FLOAT32_MAX:
            return
    ends = np.array([float(px.min()), float(px.max())]) * slope + intercept
    if not np.isfinite(ends).all() or np.abs(ends).max() > FLOAT32_MAX:
        raise InputError(f"{where}: RescaleSlope {slope:g} and RescaleIntercept {intercept:g} give values "
                         "beyond the float32 range; the header is broken")


def _dedupe(headers, paths):
    """Drop files that repeat a SOPInstanceUID (a copied slice); say how many."""
    seen, keep = set(), []
    for h, p in zip(headers, paths):
        # A frame of a multi-frame object is unique by (file, frame); a file by its SOPInstanceUID.
        uid = p if isinstance(p, tuple) else str(getattr(h, "SOPInstanceUID", "") or p)
        if uid not in seen:
            seen.add(uid)
            keep.append((h, p))
    dropped = len(headers) - len(keep)
    return [h for h, _ in keep], [p for _, p in keep], dropped


def _check_consistent(headers, iop, spacing, rows, columns, label):
    for h in headers:
        where = f"{label} slice {getattr(h, 'InstanceNumber', '?')}"
        size = (getattr(h, "Rows", None), getattr(h, "Columns", None))
        if size != (rows, columns):
            raise InputError(f"{label}: slices differ in size ({where} is {size[0]}x{size[1]})")
        if np.abs(_floats(h, "ImageOrientationPatient", 6, where) - iop).max() > 1e-4:
            raise InputError(f"{label}: slices have different orientations ({where}); "
                             "a series must share one ImageOrientationPatient")
        if np.abs(_floats(h, "PixelSpacing", 2, where) - spacing).max() > 1e-4 * max(spacing.max(), 1):
            raise InputError(f"{label}: inconsistent PixelSpacing ({where})")


def _missing_slice_note(offsets) -> str | None:
    steps = np.diff(offsets)
    typical = float(np.median(steps))
    gaps = np.nonzero(steps > 1.8 * typical)[0]
    if len(gaps) and len(steps) >= 3:
        k = int(gaps[0])
        return (f"{len(gaps)} gap(s) in the slice stack, e.g. {steps[k]:.2f} mm after slice {k + 1} "
                f"where slices are {typical:.2f} mm apart: slices may be missing")
    return None


FRAME_GROUPS = (("PlanePositionSequence", ("ImagePositionPatient",)),
                ("PlaneOrientationSequence", ("ImageOrientationPatient",)),
                ("PixelMeasuresSequence", ("PixelSpacing", "SliceThickness")),
                ("PixelValueTransformationSequence", ("RescaleSlope", "RescaleIntercept")))
COPIED_TOP_LEVEL = ("Rows", "Columns", "Modality", "SeriesInstanceUID", "FrameOfReferenceUID",
                    "PhotometricInterpretation", "Units", "DecayCorrection", "PatientWeight",
                    "RadiopharmaceuticalInformationSequence", "SeriesDate", "SeriesTime",
                    "AcquisitionDate", "AcquisitionTime", "WindowCenter", "WindowWidth")


def _expand_multiframe(path: str, ds) -> list:
    """Enhanced multi-frame object -> one (frame header, (path, frame)) per frame.

    Each frame's geometry and rescale come from its per-frame functional groups, falling back
    to the shared groups, so the rest of the import treats frames as slices."""
    from pydicom.dataset import Dataset
    shared = ds.SharedFunctionalGroupsSequence[0] if "SharedFunctionalGroupsSequence" in ds else Dataset()
    out = []
    for k, per in enumerate(ds.PerFrameFunctionalGroupsSequence):
        h = Dataset()
        for kw in COPIED_TOP_LEVEL:
            if kw in ds:
                setattr(h, kw, ds.data_element(kw).value)
        for seq_name, keywords in FRAME_GROUPS:
            for group in (per, shared):
                if seq_name in group and len(getattr(group, seq_name)):
                    item = getattr(group, seq_name)[0]
                    for kw in keywords:
                        if kw in item and kw not in h:
                            setattr(h, kw, item.data_element(kw).value)
        h.InstanceNumber = k + 1
        out.append((h, (path, k)))
    return out


BLOCK_SLICES = 64
TRANSPOSE_THREADS = 2


class _SliceBlocks:
    """Where decoded slices wait to go into the volume: blocks of BLOCK_SLICES planes, each
    transposed into the volume at once (its slice index runs fastest, so one plane alone
    would scatter single floats over all of it: three times the cost of the whole read of a
    512x512x300 CT). A full block is transposed by TRANSPOSE_THREADS workers, half of its
    rows each, while the next is read (numpy's copies release the GIL). Measured here for
    512x512x300: 0.46-0.56 s for blocks of 32 on the reading thread, 0.26-0.28 s for blocks
    of 64 on two workers. Leaving the `with` waits for the workers, so the volume is
    complete or the import failed."""

    def __init__(self, values: np.ndarray, rows: int, columns: int):
        from concurrent.futures import ThreadPoolExecutor
        self.values = values
        n = min(BLOCK_SLICES, values.shape[2])
        self.blocks = [np.empty((n, rows, columns), np.float32) for _ in range(2)]
        self.pending = [[], []]
        self.current = 0
        self.pool = ThreadPoolExecutor(TRANSPOSE_THREADS, thread_name_prefix="petct-slices")

    def plane(self, k: int) -> np.ndarray:
        """The plane slice k is decoded into (waits until its block is free again)."""
        b = k % len(self.blocks[0])
        if b == 0:
            self._wait(self.current)
        return self.blocks[self.current][b]

    def done(self, k: int):
        """Slice k is in its plane; a full block (or the last slice's) goes into the volume."""
        b = k % len(self.blocks[0])
        if b == len(self.blocks[0]) - 1 or k == self.values.shape[2] - 1:
            block, dest = self.blocks[self.current][:b + 1], self.values[:, :, k - b:k + 1]
            rows = np.array_split(np.arange(block.shape[1]), TRANSPOSE_THREADS)
            self.pending[self.current] = [
                self.pool.submit(transpose_into, dest[:, r[0]:r[-1] + 1], block[:, r[0]:r[-1] + 1])
                for r in rows if len(r)]
            self.current ^= 1

    def _wait(self, which: int):
        jobs, self.pending[which] = self.pending[which], []
        for job in jobs:
            job.result()   # a failed transposition fails the import

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.pool.shutdown(wait=True)
        if exc[0] is None:
            self._wait(0)
            self._wait(1)
        return False


def drive(steps, progress=None):
    """Run a generator of progress fractions to its end; return what it returns."""
    while True:
        try:
            fraction = next(steps)
        except StopIteration as done:
            return done.value
        if progress is not None:
            progress(fraction)


def load_series_steps(info: SeriesInfo):
    """Generator: yields the fraction of slices read, returns (Grid, notes).

    Headers first (geometry, units), then pixel data one slice at a time straight into the
    volume, so the peak is one volume plus two blocks of slices (plus a second volume only when
    uneven spacing is resampled). A caller that stops iterating cancels with nothing kept.
    CT ends in HU, PET in SUVbw or Bq/mL.
    """
    import pydicom
    label = f"{info.modality} series [{info.uid_hash}]"
    headers, sources, n_multiframe = [], [], 0
    known = info.headers if len(info.headers) == len(info.paths) else [None] * len(info.paths)
    for p, h in zip(info.paths, known):
        try:
            h = h if h is not None else pydicom.dcmread(p, stop_before_pixels=True)
            frames = _expand_multiframe(p, h) if "PerFrameFunctionalGroupsSequence" in h else [(h, p)]
        except InputError:
            raise
        except Exception as e:  # noqa: BLE001
            raise InputError(f"{label}: cannot read {os.path.basename(p)} ({type(e).__name__})") from None
        n_multiframe += len(frames) > 1 or isinstance(frames[0][1], tuple)
        headers += [f[0] for f in frames]
        sources += [f[1] for f in frames]
    headers, paths, dropped = _dedupe(headers, sources)
    notes = [f"{dropped} duplicated file(s) of the same slice ignored"] if dropped else []
    if n_multiframe:
        notes.append(f"enhanced multi-frame: {len(headers)} frames placed by their functional groups")
    ref = headers[0]
    rows, columns = int(ref.Rows), int(ref.Columns)
    if rows < 1 or columns < 1 or rows * columns > 16384 * 16384:
        raise InputError(f"{label}: implausible image size {rows}x{columns}")
    iop = _floats(ref, "ImageOrientationPatient", 6, label)
    spacing = _floats(ref, "PixelSpacing", 2, label)
    if (spacing <= 0).any():
        raise InputError(f"{label}: PixelSpacing must be positive, got {spacing.tolist()}")
    row_dir, col_dir = iop[:3], iop[3:]
    normal = np.cross(row_dir, col_dir)
    if not (abs(np.linalg.norm(row_dir) - 1) < 1e-3 and abs(np.linalg.norm(col_dir) - 1) < 1e-3
            and abs(row_dir @ col_dir) < 1e-3):
        raise InputError(f"{label}: ImageOrientationPatient is not two unit, orthogonal vectors")
    _check_consistent(headers, iop, spacing, rows, columns, label)
    positions = np.array([_floats(h, "ImagePositionPatient", 3, label) for h in headers])
    order = np.argsort(positions @ normal, kind="stable")
    headers = [headers[i] for i in order]
    paths = [paths[i] for i in order]
    positions = positions[order]
    uneven = None
    if len(headers) > 1:
        if np.any(np.diff(positions @ normal) <= 1e-6):
            raise InputError(f"{label} has two different slices at one position")
        direction, offsets, geo_notes = slice_stack_geometry(positions, normal)
        notes += geo_notes
        missing = _missing_slice_note(offsets)
        if missing:
            notes.append(missing)
        steps = np.diff(offsets)
        uniform = np.linspace(0.0, offsets[-1], len(offsets))
        if np.abs(offsets - uniform).max() > UNEVEN_TOLERANCE * steps.mean():
            uneven = offsets
        step = direction * (offsets[-1] / (len(offsets) - 1))
    else:
        try:
            thickness = float(getattr(ref, "SliceThickness", 0) or 0)
        except (TypeError, ValueError):
            thickness = 0.0
        thickness = thickness if thickness > 0 else float(spacing.min())
        step = normal * thickness
        notes.append(f"a single slice: shown as a slab {thickness:.2f} mm thick")
    from .grid import affine_from_axes
    affine = affine_from_axes(positions[0], row_dir, col_dir, step, spacing)
    limits.check_allocation((columns, rows, len(headers)), label, copies=1 if uneven is None else 2)
    values = empty_volume((columns, rows, len(headers)))
    reader = FrameReader(rows, columns, ref)
    padding = getattr(ref, "PixelPaddingValue", None)
    background = DEFAULT_BACKGROUND.get(key_of_code(info.modality), 0.0)
    n_padded = 0
    blocks = _SliceBlocks(values, rows, columns)
    plane = np.empty((rows, columns), np.float64)
    with blocks:
        for k, (h, p) in enumerate(zip(headers, paths)):
            where = f"{label} file {os.path.basename(p if isinstance(p, str) else p[0])}"
            px = reader.read(p, where, h)
            slope, intercept = _rescale(h, where)
            _check_rescaled_range(px, slope, intercept, where)
            out = blocks.plane(k)
            if slope == 1.0 and intercept == int(intercept) and abs(intercept) < 2 ** 23 and px.dtype.itemsize <= 2:
                # Integers below 2^24 plus an integer: float32 holds them exactly, as float64 would.
                np.add(px, np.float32(intercept), out=out, dtype=np.float32)
            else:
                np.multiply(px, slope, out=plane, dtype=np.float64)
                plane += intercept
                out[...] = plane
            if padding is not None:
                # Padding marks pixels outside the scanned field: empty space, not a value.
                pad = px == padding
                n_padded += int(pad.sum())
                out[pad] = background
            blocks.done(k)
            yield (k + 1) / len(headers)
    if n_padded:
        notes.append(f"{n_padded} padding pixels (PixelPaddingValue {padding}) set to empty space")
    if str(getattr(ref, "PhotometricInterpretation", "")) == "MONOCHROME1":
        # Polarity is a display instruction: the rescaled values are the quantity (HU, Bq/mL).
        notes.append("MONOCHROME1 is display polarity only: values kept as rescaled")
    if uneven is not None:
        steps = np.diff(uneven)
        values, new_step = resample_uneven(values, uneven)
        affine = affine_from_axes(positions[0], row_dir, col_dir, direction * new_step, spacing)
        notes.append(f"uneven slice spacing (steps {steps.min():.2f} to {steps.max():.2f} mm along the "
                     f"stack): resampled to {values.shape[2]} slices {new_step:.2f} mm apart by linear "
                     "interpolation between neighbouring slices; first and last slices kept exactly")
    frame = str(getattr(ref, "FrameOfReferenceUID", "") or "")
    meta = {"series_uid_hash": info.uid_hash, "frame_of_reference_hash": short_hash(frame) if frame else "",
            PATIENT_KEY: _patient_hash(ref)}
    meta.update(_window(ref))
    if info.modality == CT.code:
        return Grid(values, affine, CT.key, CT.units, CT.background, CT.empty_below, meta), notes
    if info.modality == PET.code:
        res = suv_factor(header_from_dataset(headers))
        meta.update({"suv_rule": res.rule, "suv_factor": res.factor or 0.0})
        if res.factor is not None:
            values *= np.float32(res.factor)
            return Grid(values, affine, PET.key, PET.units, PET.background, PET.empty_below, meta), notes
        notes.append(f"warning: PET kept in {res.units}, not SUVbw: {res.rule}")
        return Grid(values, affine, PET.key, res.units, 0.0, 0.0, meta), notes
    if info.modality in BY_CODE:   # MR: the rescaled signal, in its own units
        m = BY_CODE[info.modality]
        return Grid(values, affine, m.key, m.units, m.background, m.empty_below, meta), notes
    return Grid(values, affine, key_of_code(info.modality), "", float(np.nanmin(values)), -np.inf, meta), notes
