"""Segmentations as mask grids: RTSTRUCT contours, DICOM SEG, NIfTI/NRRD label maps.

Each segment becomes one mask grid (values 0..1, the fraction of the voxel inside) at the
geometry its file defines: an RTSTRUCT is rasterised onto the image it was drawn on (the
study's CT), a SEG or label map keeps its own lattice. Nothing is resampled. Every mask is
cropped to its bounding box plus one voxel (the lattice stays the same), so a whole-body
label map of a hundred organs costs the organs, not a hundred whole-body volumes.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from . import limits
from .errors import InputError
from .grid import Grid, affine_from_axes
from .modality import SEG

MASK_MODALITY = SEG.key
MASK_UNITS = "fraction"
MASK_EMPTY_BELOW = SEG.empty_below      # a fraction below this is outside (inactive in the VDB)
INSIDE_FRACTION = 0.5        # a voxel belongs to a segment when at least half of it is inside
GRID_PREFIX = "seg_"
# Distinct colours for segments whose file gives none (linear RGB).
PALETTE = ((0.1, 0.9, 0.2), (0.2, 0.5, 1.0), (1.0, 0.85, 0.1), (0.9, 0.2, 0.9), (0.1, 0.9, 0.9),
           (1.0, 0.45, 0.1), (0.6, 0.4, 1.0), (0.9, 0.9, 0.9))


@dataclass
class Segment:
    name: str
    mask: Grid       # fraction inside per voxel, at the segment's own lattice
    colour: tuple    # linear RGB 0..1
    source: str      # "RTSTRUCT", "SEG", "label map"
    label: int = 0   # the value in a label map, the segment number in a SEG, the ROI number

    def __post_init__(self):
        self.colour = clean_colour(self.colour)

    @property
    def voxels(self) -> int:
        return int((self.mask.values >= INSIDE_FRACTION).sum())

    @property
    def volume_ml(self) -> float:
        return self.voxels * voxel_volume_ml(self.mask)


def voxel_volume_ml(grid: Grid) -> float:
    """One voxel's volume in millilitres (cm^3): |det| of the affine's axes, in metres^3."""
    return abs(float(np.linalg.det(grid.affine[:3, :3]))) * 1e6


FALLBACK_COLOUR = (1.0, 1.0, 1.0)
# Segments one file may add: each becomes a grid, a mesh and an item (TotalSegmentator's whole
# body is 117); far more is a broken or hostile file, refused before any mask is built.
MAX_SEGMENTS = 1024
EXACT_LABELS = 1 << 24       # float32 holds every integer label below this exactly


def check_segment_count(count: int, path: str):
    if count > MAX_SEGMENTS:
        raise InputError(f"{limits.printable(path)} holds {count} segments; at most {MAX_SEGMENTS} are read "
                         "from one file")


def clean_colour(colour) -> tuple:
    """Three real numbers clamped to 0..1, whatever a file gave (negative, above 1, NaN, two or
    four values, text): a colour Blender gets is always one it can draw."""
    try:
        values = tuple(float(c) for c in colour)
    except (TypeError, ValueError):
        return FALLBACK_COLOUR
    if len(values) != 3 or not all(np.isfinite(values)):
        return FALLBACK_COLOUR
    return tuple(min(max(c, 0.0), 1.0) for c in values)


def mask_grid(fraction: np.ndarray, affine: np.ndarray, name: str, colour, source: str, label: int) -> Grid:
    """A segment's mask grid, cropped to its bounding box plus one voxel of background."""
    colour = clean_colour(colour)
    fraction = np.asarray(fraction, np.float32)
    inside = np.argwhere(fraction >= MASK_EMPTY_BELOW)
    if not len(inside):
        raise InputError(f"segment {name!r} is empty")
    lo = np.maximum(inside.min(axis=0) - 1, 0)
    hi = np.minimum(inside.max(axis=0) + 2, fraction.shape)
    crop = fraction[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    a = np.array(affine, float)
    a[:3, 3] = a[:3, :3] @ lo + a[:3, 3]
    return Grid(np.ascontiguousarray(crop), a, MASK_MODALITY, MASK_UNITS, 0.0, MASK_EMPTY_BELOW,
                {"seg_name": name, "seg_colour": ",".join(f"{c:.4f}" for c in colour),
                 "seg_source": source, "seg_label": int(label)})


def unique_names(taken, segments: list) -> list:
    """Each segment's name made unique among `taken` (the study's segments) and those before it
    in the list: a name in use gets " (2)", " (3)", ...; an added segment never replaces one,
    and `stats --segment NAME` names one segment."""
    used = set(taken)
    for s in segments:
        name, n = s.name, 2
        while name in used:
            name, n = f"{s.name} ({n})", n + 1
        if name != s.name:
            s.name = name
            s.mask.metadata["seg_name"] = name
        used.add(name)
    return segments


def placed_name(kind: str, taken) -> str:
    """The first free name of a placed VOI: "sphere 1", "sphere 2", ..."""
    n = 1
    while f"{kind} {n}" in taken:
        n += 1
    return f"{kind} {n}"


def segment_from_grid(grid: Grid) -> Segment:
    """A stored mask grid (read back from the study's VDB) as a Segment."""
    meta = grid.metadata
    colour = tuple(float(c) for c in str(meta.get("seg_colour", "1,1,1")).split(","))
    return Segment(str(meta.get("seg_name", "segment")), grid, colour, str(meta.get("seg_source", "")),
                   int(meta.get("seg_label", 0)))


def is_mask(grid: Grid) -> bool:
    return grid.modality == MASK_MODALITY


def _named_colour(index: int):
    return PALETTE[index % len(PALETTE)]


# --- label maps (NIfTI, NRRD) -------------------------------------------------------------

def label_names(path: str, header=None) -> dict[int, tuple[str, tuple | None]]:
    """Segment names (and colours) of a label map: a JSON sidecar (`<file>.json` or
    `<stem>.json`: {"1": "liver"} or {"1": {"name": "liver", "colour": [r, g, b]}}), else
    3D Slicer's seg.nrrd keys (SegmentN_Name, SegmentN_LabelValue, SegmentN_Color)."""
    stem = path[:-7] if path.lower().endswith(".nii.gz") else os.path.splitext(path)[0]
    for sidecar in (path + ".json", stem + ".json"):
        if os.path.isfile(sidecar):
            try:
                with open(sidecar, encoding="utf-8") as f:
                    table = json.load(f)
                return {int(k): _name_entry(v) for k, v in table.items()}
            except (ValueError, TypeError, AttributeError) as e:
                raise InputError(f"label names {limits.printable(sidecar)}: not a {{label: name}} table ({e})") from None
    names = {}
    for key, value in (header or {}).items():
        if key.startswith("Segment") and key.endswith("_Name"):
            n = key[len("Segment"):-len("_Name")]
            try:
                label = int(header.get(f"Segment{n}_LabelValue", int(n) + 1))
                colour = header.get(f"Segment{n}_Color")
                names[label] = (str(value), tuple(float(c) for c in colour.split()) if colour else None)
            except ValueError:
                continue
    return names


def _name_entry(value):
    if isinstance(value, dict):
        colour = value.get("colour", value.get("color"))
        return str(value["name"]), tuple(float(c) for c in colour) if colour else None
    return str(value), None


def load_label_map(path: str, allow_outside_data: bool = False) -> tuple[list[Segment], list[str]]:
    """One segment per non-zero label of a NIfTI or NRRD label map, at its own lattice."""
    from . import volume_files
    lower = path.lower()
    header = None
    if lower.endswith((".nii", ".nii.gz")):
        grid, _ = volume_files.load_nifti(path, MASK_MODALITY)
    elif lower.endswith((".nrrd", ".nhdr")):
        import nrrd
        grid, _ = volume_files.load_nrrd(path, MASK_MODALITY, allow_outside_data)
        header = nrrd.read_header(path)
    else:
        raise InputError(f"not a label map (.nii, .nii.gz, .nrrd, .nhdr): {limits.printable(path)}")
    values = grid.sanitized()
    if np.any(values < 0) or np.any(values != np.round(values)):
        raise InputError(f"label map {limits.printable(path)} holds negative or non-integer values: "
                         "a label map holds whole labels (0 = background)")
    if values.size and float(values.max()) >= EXACT_LABELS:
        raise InputError(f"label map {limits.printable(path)} holds labels of {EXACT_LABELS:,} or more, which "
                         "cannot be kept apart here (renumber them below that)")
    labels = [int(v) for v in np.unique(values) if v > 0]
    check_segment_count(len(labels), path)
    if not labels:
        raise InputError(f"label map {limits.printable(path)} has no labelled voxel")
    names = label_names(path, header)
    segments = []
    base = os.path.basename(path).split(".")[0]
    for n, label in enumerate(labels):
        name, colour = names.get(label, (f"{base} {label}" if len(labels) > 1 else base, None))
        colour = colour or _named_colour(n)
        segments.append(Segment(name, mask_grid(values == label, grid.affine, name, colour, "label map", label),
                                colour, "label map", label))
    notes = [f"segmentation: label map {values.shape[0]}x{values.shape[1]}x{values.shape[2]}, "
             f"{len(labels)} segment(s)" + ("" if names else " (no names given: named by label)")]
    return segments, notes


# --- RTSTRUCT ------------------------------------------------------------------------------

def fill_even_odd(polygons_ij: list[np.ndarray], shape_ij: tuple[int, int]) -> np.ndarray:
    """Voxel centres inside the polygons by the even-odd rule: a hole (a contour inside
    another on the same slice) is left out, and separate contours add up, as RTSTRUCT
    writers mean them. polygons_ij: (n, 2) vertex arrays in voxel index units."""
    inside = np.zeros(shape_ij, bool)
    edges = []
    for poly in polygons_ij:
        p = np.asarray(poly, float)
        edges.append(np.stack([p, np.roll(p, -1, axis=0)], axis=1))
    if not edges:
        return inside
    e = np.concatenate(edges)                 # (m, 2 ends, 2 coords)
    x0, y0, x1, y1 = e[:, 0, 0], e[:, 0, 1], e[:, 1, 0], e[:, 1, 1]
    j_lo = max(0, int(np.ceil(min(y0.min(), y1.min()))))
    j_hi = min(shape_ij[1] - 1, int(np.floor(max(y0.max(), y1.max()))))
    centres = np.arange(shape_ij[0], dtype=float)
    for j in range(j_lo, j_hi + 1):
        # Half-open rule: an edge counts when the row lies in [min y, max y), so a vertex on
        # the row is crossed once and horizontal edges never.
        crosses = (y0 <= j) != (y1 <= j)
        if not crosses.any():
            continue
        xa, ya, xb, yb = x0[crosses], y0[crosses], x1[crosses], y1[crosses]
        xs = np.sort(xa + (j - ya) * (xb - xa) / (yb - ya))
        inside[:, j] = np.searchsorted(xs, centres, side="right") % 2 == 1
    return inside


def _plane_ranges(planes: np.ndarray) -> list[tuple[float, float]]:
    """The slice range [lo, hi) each contour plane stands for: half-way to its neighbours
    (contours drawn every other slice fill the slices between), half a slice at the ends."""
    ranges = []
    for n, p in enumerate(planes):
        lo = p - (max(0.5, (p - planes[n - 1]) / 2) if n else 0.5)
        hi = p + (max(0.5, (planes[n + 1] - p) / 2) if n + 1 < len(planes) else 0.5)
        ranges.append((lo, hi))
    return ranges


PLANE_TOLERANCE = 0.02   # a contour is in one image plane when its slice index varies less


def rasterise_contours(contours_mm: list[np.ndarray], image: Grid, name: str) -> tuple[np.ndarray, list[str]]:
    """Closed planar contours (patient mm) as a boolean mask on the image's lattice."""
    shape = image.shape
    mask = np.zeros(shape, bool)
    by_plane: dict[float, list[np.ndarray]] = {}
    notes = []
    for pts in contours_mm:
        ijk = image.world_to_index(np.asarray(pts, float) * 1e-3)
        k = ijk[:, 2]
        if k.max() - k.min() > PLANE_TOLERANCE:
            raise InputError(f"RTSTRUCT ROI {name!r}: a contour does not lie in one slice plane of the image "
                             f"(slice index {k.min():.2f} to {k.max():.2f}): drawn on another image?")
        by_plane.setdefault(round(float(k.mean()), 3), []).append(ijk[:, :2])
    planes = np.array(sorted(by_plane))
    outside = [p for p in planes if p < -0.5 or p > shape[2] - 0.5]
    if len(outside) == len(planes):
        raise InputError(f"RTSTRUCT ROI {name!r}: every contour lies outside the image's slices")
    if outside:
        notes.append(f"segmentation {name}: {len(outside)} contour plane(s) outside the image, left out")
    between = sum(1 for p in planes if abs(p - round(p)) > PLANE_TOLERANCE)
    if between:
        notes.append(f"segmentation {name}: {between} contour plane(s) between image slices: "
                     "each given to the nearest slice")
    for p, (lo, hi) in zip(planes, _plane_ranges(planes)):
        slices = [s for s in range(shape[2]) if lo <= s < hi]
        if not slices:
            continue
        fill = fill_even_odd(by_plane[p], shape[:2])
        for s in slices:
            mask[:, :, s] |= fill
    return mask, notes


def load_rtstruct(path: str, image: Grid) -> tuple[list[Segment], list[str]]:
    """Every ROI of an RTSTRUCT with closed planar contours, rasterised onto `image` (the
    study's CT, in patient space). The file must share the image's frame of reference."""
    ds = _read_dicom(path, "RTSTRUCT")
    _check_frame(ds, path, image, [str(r.FrameOfReferenceUID) for r in
                                   getattr(ds, "ReferencedFrameOfReferenceSequence", [])])
    names = {int(r.ROINumber): str(getattr(r, "ROIName", f"ROI {r.ROINumber}"))
             for r in getattr(ds, "StructureSetROISequence", [])}
    segments, notes = [], []
    check_segment_count(len(getattr(ds, "ROIContourSequence", [])), path)
    for n, roi in enumerate(getattr(ds, "ROIContourSequence", [])):
        number = int(getattr(roi, "ReferencedROINumber", n + 1))
        name = names.get(number, f"ROI {number}")
        contours, kinds = [], set()
        for c in getattr(roi, "ContourSequence", []):
            kind = str(getattr(c, "ContourGeometricType", "CLOSED_PLANAR"))
            data = np.asarray(getattr(c, "ContourData", []), float)
            if kind != "CLOSED_PLANAR" or len(data) < 9 or len(data) % 3:
                kinds.add(kind if kind != "CLOSED_PLANAR" else "fewer than 3 points")
                continue
            contours.append(data.reshape(-1, 3))
        if kinds:
            notes.append(f"segmentation {name}: contours skipped ({', '.join(sorted(kinds))})")
        if not contours:
            notes.append(f"segmentation {name}: no closed contour, left out")
            continue
        mask, more = rasterise_contours(contours, image, name)
        notes += more
        if not mask.any():
            notes.append(f"segmentation {name}: its contours enclose no voxel centre, left out")
            continue
        colour = _display_colour(roi, n)
        segments.append(Segment(name, mask_grid(mask, image.affine, name, colour, "RTSTRUCT", number),
                                colour, "RTSTRUCT", number))
    if not segments:
        raise InputError(f"RTSTRUCT {limits.printable(path)}: no ROI with closed contours inside the image")
    notes.insert(0, f"segmentation: RTSTRUCT, {len(segments)} ROI(s) rasterised onto the image lattice "
                    "(even-odd rule: inner contours are holes)")
    return segments, notes


def _display_colour(roi, n: int):
    colour = getattr(roi, "ROIDisplayColor", None)
    if colour is not None and len(colour) == 3:
        try:   # sRGB 8-bit -> linear; a value outside 0..255 is clamped (a negative one has no power)
            return tuple((min(max(float(c), 0.0), 255.0) / 255.0) ** 2.2 for c in colour)
        except (TypeError, ValueError):
            return _named_colour(n)
    return _named_colour(n)


def _read_dicom(path: str, modality: str):
    import pydicom
    limits.require_regular_file(path, modality)
    try:
        ds = pydicom.dcmread(path)
    except Exception as e:  # pydicom raises many kinds for non-DICOM files
        raise InputError(f"cannot read {modality} {limits.printable(path)}: {limits.printable(e)}") from None
    if str(getattr(ds, "Modality", "")) != modality:
        raise InputError(f"{limits.printable(path)} is a {getattr(ds, 'Modality', 'non-DICOM')} object, "
                         f"not {modality}")
    return ds


def _check_frame(ds, path: str, image: Grid, uids: list[str]):
    """A segmentation drawn in another frame of reference than the image is refused: its
    coordinates mean nothing there. An image without one (NIfTI) cannot be checked."""
    from .dicom_read import short_hash
    want = image.metadata.get("frame_of_reference_hash")
    if not want or not uids:
        return
    if want not in {short_hash(u) for u in uids}:
        raise InputError(f"{limits.printable(path)}: its FrameOfReferenceUID differs from the image's: "
                         "the segmentation belongs to another scan or registration")


# --- DICOM SEG -----------------------------------------------------------------------------

def load_seg(path: str, image: Grid | None = None) -> tuple[list[Segment], list[str]]:
    """A DICOM SEG (binary or fractional): one segment per SegmentSequence item, at the
    SEG's own lattice (its frames' positions and orientation), fractions 0..1."""
    ds = _read_dicom(path, "SEG")
    if image is not None:
        _check_frame(ds, path, image, [str(getattr(ds, "FrameOfReferenceUID", ""))])
    kind = str(getattr(ds, "SegmentationType", "BINARY"))
    try:
        frames = np.asarray(ds.pixel_array, np.float32)
    except Exception as e:  # missing or garbled pixel data
        raise InputError(f"SEG {limits.printable(path)}: cannot read its frames ({limits.printable(e)})") from None
    if frames.ndim == 2:
        frames = frames[None]
    if kind == "FRACTIONAL":
        frames /= float(getattr(ds, "MaximumFractionalValue", 255))
    shared = ds.SharedFunctionalGroupsSequence[0] if "SharedFunctionalGroupsSequence" in ds else None
    per_frame = ds.PerFrameFunctionalGroupsSequence
    if len(per_frame) != len(frames):
        raise InputError(f"SEG {limits.printable(path)}: {len(frames)} frames but {len(per_frame)} frame descriptions")

    def item(group, seq, attr):
        for g in (group, shared):
            if g is not None and seq in g:
                return getattr(g[seq].value[0], attr)
        raise InputError(f"SEG {limits.printable(path)}: no {attr} in {seq}")

    iop = np.asarray(item(per_frame[0], "PlaneOrientationSequence", "ImageOrientationPatient"), float)
    spacing = np.asarray(item(per_frame[0], "PixelMeasuresSequence", "PixelSpacing"), float)
    normal = np.cross(iop[:3], iop[3:])
    positions = np.array([item(g, "PlanePositionSequence", "ImagePositionPatient") for g in per_frame], float)
    numbers = np.array([int(item(g, "SegmentIdentificationSequence", "ReferencedSegmentNumber"))
                        for g in per_frame])
    offsets = positions @ normal
    step = _seg_slice_step(ds, shared, offsets)
    origin_offset = offsets.min()
    k_of_frame = np.round((offsets - origin_offset) / step).astype(int)
    if np.abs((offsets - origin_offset) / step - k_of_frame).max() > 0.05:
        raise InputError(f"SEG {limits.printable(path)}: its frames do not lie on one slice lattice")
    nk = int(k_of_frame.max()) + 1
    rows, cols = frames.shape[1], frames.shape[2]
    limits.check_allocation((cols, rows, nk), f"SEG {limits.printable(path)}")
    first = positions[np.argmin(offsets)]
    # The in-plane origin of every frame must agree (one lattice): project out the normal.
    inplane = positions - np.outer(offsets - origin_offset, normal)
    if np.abs(inplane - first).max() > 0.01 * min(spacing):
        raise InputError(f"SEG {limits.printable(path)}: its frames are not stacked on one lattice")
    affine = affine_from_axes(first, iop[:3], iop[3:], normal * step, spacing)
    labels = {int(s.SegmentNumber): s for s in ds.SegmentSequence}
    check_segment_count(len(labels), path)
    segments = []
    for n, (number, desc) in enumerate(sorted(labels.items())):
        chosen = numbers == number
        if not chosen.any():
            continue
        volume = np.zeros((cols, rows, nk), np.float32)
        for f in np.nonzero(chosen)[0]:
            volume[:, :, k_of_frame[f]] = np.maximum(volume[:, :, k_of_frame[f]], frames[f].T)
        if not volume.any():
            continue
        name = str(getattr(desc, "SegmentLabel", f"segment {number}"))
        colour = _cielab_colour(getattr(desc, "RecommendedDisplayCIELabValue", None)) or _named_colour(n)
        segments.append(Segment(name, mask_grid(volume, affine, name, colour, "SEG", number), colour, "SEG", number))
    if not segments:
        raise InputError(f"SEG {limits.printable(path)}: no segment has a voxel")
    return segments, [f"segmentation: DICOM SEG ({kind.lower()}), {len(segments)} segment(s) at its own lattice"]


def _seg_slice_step(ds, shared, offsets) -> float:
    step = None
    if shared is not None and "PixelMeasuresSequence" in shared:
        step = getattr(shared.PixelMeasuresSequence[0], "SpacingBetweenSlices", None)
    if step:
        return float(step)
    diffs = np.diff(np.unique(np.round(offsets, 4)))
    return float(diffs.min()) if len(diffs) else 1.0


def _cielab_colour(lab16):
    """DICOM's CIELab (0..65535 scaled, D65) as linear RGB, or None."""
    if lab16 is None or len(lab16) != 3:
        return None
    L = lab16[0] / 65535.0 * 100.0
    a, b = lab16[1] / 65535.0 * 255.0 - 128.0, lab16[2] / 65535.0 * 255.0 - 128.0
    fy = (L + 16.0) / 116.0
    fx, fz = fy + a / 500.0, fy - b / 200.0

    def finv(t):
        return t ** 3 if t ** 3 > 0.008856 else (t - 16.0 / 116.0) / 7.787
    xyz = np.array([0.95047 * finv(fx), finv(fy), 1.08883 * finv(fz)])
    m = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
    return tuple(float(c) for c in np.clip(m @ xyz, 0.0, 1.0))


# --- shapes the user places ------------------------------------------------------------------

SHAPE_SUBSAMPLES = 4     # per axis: a voxel's inside fraction from 4^3 points


def shape_segment(image: Grid, name: str, inside_mm, lo_mm, hi_mm, colour=(1.0, 0.85, 0.1)) -> Segment:
    """A VOI the user places (sphere, box) as a fractional mask on the image's lattice:
    each voxel's fraction inside from SHAPE_SUBSAMPLES^3 points; `inside_mm(points)` says
    which patient-space points (mm, (n, 3)) are in; lo_mm/hi_mm bound the shape."""
    corners = np.array([[x, y, z] for x in (lo_mm[0], hi_mm[0]) for y in (lo_mm[1], hi_mm[1])
                        for z in (lo_mm[2], hi_mm[2])], float)
    ijk = image.world_to_index(corners * 1e-3)
    lo = np.maximum(np.floor(ijk.min(axis=0)).astype(int) - 1, 0)
    hi = np.minimum(np.ceil(ijk.max(axis=0)).astype(int) + 2, image.shape)
    if np.any(hi <= lo):
        raise InputError(f"VOI {name!r} lies outside the image")
    fraction = np.zeros(image.shape, np.float32)
    sub = (np.arange(SHAPE_SUBSAMPLES) + 0.5) / SHAPE_SUBSAMPLES - 0.5
    offsets = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), indexing="ij")
    for k in range(lo[2], hi[2]):          # a slice at a time: bounded memory for any size
        centres = np.stack([ii.ravel(), jj.ravel(), np.full(ii.size, k)], axis=1).astype(float)
        points = (centres[:, None, :] + offsets[None]).reshape(-1, 3)
        inside = inside_mm(image.index_to_world(points) * 1e3).reshape(len(centres), -1).mean(axis=1)
        fraction[lo[0]:hi[0], lo[1]:hi[1], k] = inside.reshape(ii.shape)
    if not (fraction >= INSIDE_FRACTION).any():
        raise InputError(f"VOI {name!r} holds no voxel of the image (smaller than half a voxel?)")
    return Segment(name, mask_grid(fraction, image.affine, name, colour, "VOI", 0), colour, "VOI", 0)


def sphere_segment(image: Grid, centre_mm, radius_mm: float, name: str = "sphere") -> Segment:
    c = np.asarray(centre_mm, float)
    if not radius_mm > 0:
        raise InputError("a sphere VOI needs a radius > 0 mm")
    return shape_segment(image, name, lambda p: np.linalg.norm(p - c, axis=1) <= radius_mm,
                         c - radius_mm, c + radius_mm)


def box_segment(image: Grid, lo_mm, hi_mm, name: str = "box") -> Segment:
    lo, hi = np.minimum(lo_mm, hi_mm).astype(float), np.maximum(lo_mm, hi_mm).astype(float)
    if np.any(hi - lo <= 0):
        raise InputError("a box VOI needs a size > 0 mm along every axis")
    return shape_segment(image, name, lambda p: np.all((p >= lo) & (p <= hi), axis=1), lo, hi)


# --- any file ------------------------------------------------------------------------------

def load_segmentation(path: str, image: Grid, allow_outside_data: bool = False) -> tuple[list[Segment], list[str]]:
    """Segments from a file, whatever its kind: NIfTI/NRRD label map, RTSTRUCT or SEG."""
    if not os.path.exists(path):
        raise InputError(f"segmentation path does not exist: {limits.printable(path)}")
    if path.lower().endswith((".nii", ".nii.gz", ".nrrd", ".nhdr")):
        segments, notes = load_label_map(path, allow_outside_data)
        _check_overlap(segments, image, path)
        return segments, notes
    if os.path.isdir(path):
        files = [os.path.join(path, f) for f in sorted(os.listdir(path))]
        files = [f for f in files if os.path.isfile(f)]
        if len(files) != 1:
            raise InputError(f"segmentation folder {limits.printable(path)} holds {len(files)} files: "
                             "name the RTSTRUCT or SEG file")
        path = files[0]
    import pydicom
    try:
        modality = str(pydicom.dcmread(path, stop_before_pixels=True, specific_tags=["Modality"]).Modality)
    except Exception:  # noqa: BLE001 - not DICOM: say what is accepted
        raise InputError(f"{limits.printable(path)} is no segmentation (RTSTRUCT, SEG, NIfTI or NRRD label map)") from None
    if modality == "RTSTRUCT":
        return load_rtstruct(path, image)
    if modality == "SEG":
        segments, notes = load_seg(path, image)
        _check_overlap(segments, image, path)
        return segments, notes
    raise InputError(f"{limits.printable(path)} is a DICOM {modality} object, not RTSTRUCT or SEG")


def _check_overlap(segments: list[Segment], image: Grid, path: str):
    """Labels outside the image are a mismatched file: refuse when a segment's box does not
    meet the image's at all (placed by its own geometry, it would float beside the study)."""
    corners = image.corners_world(0.5)
    lo_i, hi_i = corners.min(axis=0), corners.max(axis=0)
    for s in segments:
        c = s.mask.corners_world(0.5)
        if np.any(c.min(axis=0) > hi_i) or np.any(c.max(axis=0) < lo_i):
            raise InputError(f"segmentation {limits.printable(path)}: segment {s.name!r} lies outside the image "
                             "(another scan, or a geometry the file does not state)")


def centroid_mm(grid: Grid) -> np.ndarray:
    """The mask's centroid in patient space (mm), weighted by the inside fraction."""
    w = np.where(grid.values >= INSIDE_FRACTION, grid.values, 0.0)
    ijk = np.argwhere(w > 0)
    weights = w[w > 0]
    return grid.index_to_world((ijk * weights[:, None]).sum(axis=0) / weights.sum()) * 1e3


def grid_name(index: int) -> str:
    """The VDB grid name of a study's index-th segment (seg_1, seg_2, ...)."""
    return f"{GRID_PREFIX}{index}"
