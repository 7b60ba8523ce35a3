"""Write a Grid as a DICOM image series (CT Image or PET Image Storage) with pydicom.

Used for the digital phantom, so that the demo reads it back through the same import
path a user's study takes. Axis-aligned grids only (the phantom's); headers carry what
import needs: geometry, rescale, PET Units BQML and the radiopharmaceutical data for SUV.
"""
from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass

import numpy as np

from .grid import Grid
from .modality import BY_KEY
from .suv import F18_HALF_LIFE_S

PATIENT_NAME = "DOE^JANE"
PATIENT_ID = "PID-0042-SYNTH"
CT_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.2"
PET_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.128"


@dataclass
class StudyInfo:
    """Identifiers and acquisition facts shared by the series of one (synthetic) study."""
    study_uid: str
    frame_of_reference_uid: str
    patient_weight_kg: float = 70.0
    injected_dose_bq: float = 370e6
    injection_to_scan_s: float = 3600.0
    scan_start: dt.datetime = dt.datetime(2026, 1, 1, 10, 0, 0)

    @classmethod
    def new(cls, **kw) -> "StudyInfo":
        from pydicom.uid import generate_uid
        return cls(generate_uid(), generate_uid(), **kw)

    def suv_to_bqml(self) -> float:
        """Bq/mL per SUVbw at scan start (DecayCorrection START)."""
        decayed = self.injected_dose_bq * 2.0 ** (-self.injection_to_scan_s / F18_HALF_LIFE_S)
        return decayed / (self.patient_weight_kg * 1000.0)


def _base_dataset(grid: Grid, info: StudyInfo, sop_class: str, series_uid: str, k: int):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = sop_class
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    # Deliberately name-like, so tests can prove names and IDs never reach logs or files.
    ds.PatientName = PATIENT_NAME
    ds.PatientID = PATIENT_ID
    ds.PatientSex = "O"
    ds.PatientWeight = f"{info.patient_weight_kg:g}"
    ds.StudyInstanceUID = info.study_uid
    ds.SeriesInstanceUID = series_uid
    ds.FrameOfReferenceUID = info.frame_of_reference_uid
    ds.Modality = BY_KEY[grid.modality].code
    ds.Manufacturer = "PET/CT Fusion digital phantom"
    day = info.scan_start.strftime("%Y%m%d")
    ds.StudyDate = ds.SeriesDate = ds.AcquisitionDate = day
    ds.StudyTime = ds.SeriesTime = ds.AcquisitionTime = info.scan_start.strftime("%H%M%S")
    ds.InstanceNumber = k + 1
    a = grid.affine
    ds.ImagePositionPatient = [f"{v:.6f}" for v in grid.index_to_world([0, 0, k]) * 1e3]
    row = a[:3, 0] / np.linalg.norm(a[:3, 0])
    col = a[:3, 1] / np.linalg.norm(a[:3, 1])
    ds.ImageOrientationPatient = [f"{v:.6f}" for v in (*row, *col)]
    sp = grid.spacing_mm
    ds.PixelSpacing = [f"{sp[1]:.6f}", f"{sp[0]:.6f}"]  # row spacing (j), column spacing (i)
    ds.SliceThickness = f"{sp[2]:.6f}"
    ds.Rows, ds.Columns = grid.shape[1], grid.shape[0]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = ds.BitsStored = 16
    ds.HighBit = 15
    return ds


SERIES_FILE = re.compile(r"(CT|PT)_\d{4}\.dcm")   # the names this writer gives its files


def _write(ds, path):
    from . import safe_write
    with safe_write.replacing(path, what="DICOM file") as tmp:
        ds.save_as(tmp, enforce_file_format=True)


def write_ct_series(grid: Grid, folder: str, info: StudyInfo) -> list[str]:
    """CT in HU, stored as signed 16-bit with RescaleIntercept -1024 (as many scanners do)."""
    from pydicom.uid import generate_uid
    os.makedirs(folder, exist_ok=True)
    series = generate_uid()
    paths = []
    for k in range(grid.shape[2]):
        ds = _base_dataset(grid, info, CT_IMAGE_STORAGE, series, k)
        ds.SeriesDescription = "Phantom CT"
        ds.ImageType = ["ORIGINAL", "PRIMARY", "AXIAL"]
        ds.PixelRepresentation = 1
        ds.RescaleIntercept, ds.RescaleSlope, ds.RescaleType = "-1024", "1", "HU"
        stored = np.clip(np.rint(grid.values[:, :, k].T + 1024), -32768, 32767).astype(np.int16)
        ds.PixelData = stored.tobytes()
        path = os.path.join(folder, f"CT_{k + 1:04d}.dcm")
        _write(ds, path)
        paths.append(path)
    return paths


def write_pet_series(grid_suv: Grid, folder: str, info: StudyInfo) -> list[str]:
    """PET in Bq/mL (Units BQML, DecayCorrection START), uint16 with a RescaleSlope per slice."""
    from pydicom.dataset import Dataset
    from pydicom.uid import generate_uid
    os.makedirs(folder, exist_ok=True)
    series = generate_uid()
    bqml = grid_suv.values.astype(np.float64) * info.suv_to_bqml()
    inj = info.scan_start - dt.timedelta(seconds=info.injection_to_scan_s)
    paths = []
    for k in range(grid_suv.shape[2]):
        ds = _base_dataset(grid_suv, info, PET_IMAGE_STORAGE, series, k)
        ds.SeriesDescription = "Phantom PET"
        ds.ImageType = ["ORIGINAL", "PRIMARY"]
        ds.Units, ds.DecayCorrection = "BQML", "START"
        ds.CorrectedImage = ["ATTN", "DECY"]
        ds.NumberOfSlices = grid_suv.shape[2]
        rp = Dataset()
        rp.Radiopharmaceutical = "Fluorodeoxyglucose"
        rp.RadionuclideTotalDose = f"{info.injected_dose_bq:.1f}"
        rp.RadionuclideHalfLife = f"{F18_HALF_LIFE_S}"
        rp.RadiopharmaceuticalStartTime = inj.strftime("%H%M%S")
        rp.RadiopharmaceuticalStartDateTime = inj.strftime("%Y%m%d%H%M%S")
        ds.RadiopharmaceuticalInformationSequence = [rp]
        ds.PixelRepresentation = 0
        plane = np.clip(bqml[:, :, k].T, 0, None)
        slope = max(float(plane.max()) / 65535.0, 1e-6)
        ds.RescaleIntercept, ds.RescaleSlope = "0", f"{slope:.8g}"
        ds.PixelData = np.rint(plane / float(ds.RescaleSlope)).clip(0, 65535).astype(np.uint16).tobytes()
        path = os.path.join(folder, f"PT_{k + 1:04d}.dcm")
        _write(ds, path)
        paths.append(path)
    return paths


ENHANCED_CT_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.2.1"


def write_enhanced_ct(grid: Grid, path: str, info: StudyInfo) -> str:
    """CT as one Enhanced CT Image object: frames placed by per-frame functional groups."""
    from pydicom.dataset import Dataset
    from pydicom.uid import generate_uid
    ds = _base_dataset(grid, info, ENHANCED_CT_IMAGE_STORAGE, generate_uid(), 0)
    for kw in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing", "SliceThickness",
               "InstanceNumber"):
        delattr(ds, kw)
    ds.SeriesDescription = "Phantom CT (enhanced)"
    ds.NumberOfFrames = grid.shape[2]
    ds.PixelRepresentation = 1
    shared = Dataset()
    measures, orient, rescale = Dataset(), Dataset(), Dataset()
    sp = grid.spacing_mm
    measures.PixelSpacing = [f"{sp[1]:.6f}", f"{sp[0]:.6f}"]
    measures.SliceThickness = f"{sp[2]:.6f}"
    a = grid.affine
    row = a[:3, 0] / np.linalg.norm(a[:3, 0])
    col = a[:3, 1] / np.linalg.norm(a[:3, 1])
    orient.ImageOrientationPatient = [f"{v:.6f}" for v in (*row, *col)]
    rescale.RescaleIntercept, rescale.RescaleSlope, rescale.RescaleType = "-1024", "1", "HU"
    shared.PixelMeasuresSequence = [measures]
    shared.PlaneOrientationSequence = [orient]
    shared.PixelValueTransformationSequence = [rescale]
    ds.SharedFunctionalGroupsSequence = [shared]
    frames = []
    for k in range(grid.shape[2]):
        per, pos = Dataset(), Dataset()
        pos.ImagePositionPatient = [f"{v:.6f}" for v in grid.index_to_world([0, 0, k]) * 1e3]
        per.PlanePositionSequence = [pos]
        frames.append(per)
    ds.PerFrameFunctionalGroupsSequence = frames
    stored = np.clip(np.rint(np.transpose(grid.values, (2, 1, 0)) + 1024), -32768, 32767).astype(np.int16)
    ds.PixelData = stored.tobytes()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    _write(ds, path)
    return path
