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

from .errors import InputError
from .grid import DEFAULT_BACKGROUND, DEFAULT_EMPTY_BELOW, Grid
from .suv import header_from_dataset, suv_factor

NON_IMAGE_MODALITIES = {"RTSTRUCT", "SEG", "SR", "RTPLAN", "RTDOSE", "PR", "KO", "REG", "DOC"}
UNEVEN_TOLERANCE = 0.1  # a slice may sit this fraction of a step off the uniform grid


@dataclass
class SeriesInfo:
    uid_hash: str           # never the UID itself in logs: a short hash
    series_uid: str
    modality: str
    description: str
    paths: list[str] = field(default_factory=list)
    rows: int = 0
    columns: int = 0

    def summary(self) -> str:
        return (f"{self.modality} '{self.description}' {len(self.paths)} slices "
                f"{self.columns}x{self.rows} [{self.uid_hash}]")


def short_hash(uid: str) -> str:
    return hashlib.sha256(uid.encode()).hexdigest()[:12]


def scan_folder(path: str) -> tuple[list[SeriesInfo], list[str]]:
    """Group the DICOM files under path by SeriesInstanceUID. Returns (image series, skipped)."""
    import pydicom
    from pydicom.errors import InvalidDicomError
    files = [path] if os.path.isfile(path) else sorted(
        os.path.join(d, f) for d, _, fs in os.walk(path) for f in fs)
    if not files:
        raise InputError(f"no files found in {path}")
    series: dict[str, SeriesInfo] = {}
    skipped = []
    for f in files:
        try:
            ds = pydicom.dcmread(f, stop_before_pixels=True)
        except (InvalidDicomError, OSError, ValueError):
            skipped.append(f"{os.path.basename(f)}: not DICOM")
            continue
        modality = str(getattr(ds, "Modality", "") or "")
        if modality in NON_IMAGE_MODALITIES or "Rows" not in ds:
            skipped.append(f"{os.path.basename(f)}: {modality or 'non-image'} object ignored")
            continue
        uid = str(getattr(ds, "SeriesInstanceUID", "") or "no-series-uid")
        if uid not in series:
            series[uid] = SeriesInfo(short_hash(uid), uid, modality,
                                     str(getattr(ds, "SeriesDescription", "") or ""),
                                     rows=int(ds.Rows), columns=int(ds.Columns))
        series[uid].paths.append(f)
    if not series:
        raise InputError(f"no DICOM image series in {path}")
    return list(series.values()), skipped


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


def load_series(info: SeriesInfo) -> Grid:
    """Read one series into a Grid (CT in HU, PET in SUVbw or Bq/mL)."""
    import pydicom
    datasets = [pydicom.dcmread(p) for p in info.paths]
    ref = datasets[0]
    iop = np.array([float(v) for v in ref.ImageOrientationPatient])
    row_dir, col_dir = iop[:3], iop[3:]
    normal = np.cross(row_dir, col_dir)
    positions = np.array([[float(v) for v in ds.ImagePositionPatient] for ds in datasets])
    order = np.argsort(positions @ normal)
    datasets = [datasets[i] for i in order]
    positions = positions[order]
    depth = positions @ normal
    if len(datasets) > 1:
        steps = np.diff(depth)
        if np.any(steps <= 1e-6):
            raise InputError(f"{info.modality} series [{info.uid_hash}] has two slices at one position")
        step = (positions[-1] - positions[0]) / (len(datasets) - 1)
        mean_step = float(np.linalg.norm(step))
        uniform = positions[0] + np.arange(len(datasets))[:, None] * step
        off = np.linalg.norm(positions - uniform, axis=1).max()
        if off > UNEVEN_TOLERANCE * mean_step:
            raise InputError(f"{info.modality} series [{info.uid_hash}] has uneven slice spacing "
                             f"(a slice lies {off:.2f} mm off a uniform grid)")
    else:
        thickness = float(getattr(ref, "SliceThickness", 0) or 0) or 1.0
        step = normal * thickness
    spacing = [float(v) for v in ref.PixelSpacing]
    from .grid import affine_from_axes
    affine = affine_from_axes(positions[0], row_dir, col_dir, step, spacing)
    values = np.empty((info.columns, info.rows, len(datasets)), np.float32)
    for k, ds in enumerate(datasets):
        px = ds.pixel_array.astype(np.float64)
        slope = float(getattr(ds, "RescaleSlope", 1) or 1)
        intercept = float(getattr(ds, "RescaleIntercept", 0) or 0)
        if str(getattr(ds, "PhotometricInterpretation", "")) == "MONOCHROME1":
            px = px.max() + px.min() - px
        values[:, :, k] = (px * slope + intercept).T
    meta = {"series_uid_hash": info.uid_hash,
            "frame_of_reference_hash": short_hash(str(getattr(ref, "FrameOfReferenceUID", "")))}
    meta.update(_window(ref))
    if info.modality == "CT":
        return Grid(values, affine, "CT", "HU", DEFAULT_BACKGROUND["CT"], DEFAULT_EMPTY_BELOW["CT"], meta)
    if info.modality == "PT":
        res = suv_factor(header_from_dataset(datasets))
        meta.update({"suv_rule": res.rule, "suv_factor": res.factor or 0.0})
        if res.factor is not None:
            values *= np.float32(res.factor)
            return Grid(values, affine, "PT", "SUVbw", 0.0, DEFAULT_EMPTY_BELOW["PT"], meta)
        return Grid(values, affine, "PT", res.units, 0.0, 0.0, meta)
    return Grid(values, affine, info.modality, "", float(np.nanmin(values)), -np.inf, meta)
