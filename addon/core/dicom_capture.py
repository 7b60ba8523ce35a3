"""A rendered picture as a DICOM Secondary Capture image, for a PACS or a viewer.

No patient data by default: the patient and study attributes are present and empty (type 2), a
new study and series hold the one instance. With the patient module of the study's source
series (patient_module, from a folder the caller names and this module checks against the
study's series hashes), the picture is filed with the study it was rendered from. Written to a
temporary name, read back with pydicom and renamed (core/safe_write).
"""
from __future__ import annotations

import datetime as dt
import os

import numpy as np

from . import safe_write
from .errors import InputError
from .imageio import srgb_encode
from .limits import printable

SECONDARY_CAPTURE = "1.2.840.10008.5.1.4.1.1.7"
# What a PACS files a picture by: copied from the source series only when the user asks.
PATIENT_AND_STUDY = ("PatientName", "PatientID", "PatientBirthDate", "PatientSex", "StudyInstanceUID", "StudyDate",
                     "StudyTime", "StudyID", "AccessionNumber", "ReferringPhysicianName", "StudyDescription")


def patient_module(folder: str, series_hashes: set) -> dict:
    """The patient and study attributes of the first series in `folder` whose SeriesInstanceUID
    hash is one of the study's (a folder holding none of them is refused: it is another study)."""
    from . import dicom_read
    import pydicom
    scan = dicom_read.scan_folder(folder)
    match = next((s for s in scan.series if s.uid_hash in series_hashes), None)
    if match is None:
        raise InputError(f"--keep-patient {printable(folder)} holds none of this study's series; name the "
                         "folder its CT or PET was imported from")
    first = match.paths[0] if isinstance(match.paths[0], str) else match.paths[0][0]
    try:
        ds = pydicom.dcmread(first, stop_before_pixels=True)
    except Exception as e:  # noqa: BLE001 - a file that scanned but no longer reads: the user's to know
        raise InputError(f"--keep-patient: cannot read {printable(os.path.basename(first))} ({type(e).__name__})") from None
    return {k: ds.get(k) for k in PATIENT_AND_STUDY if k in ds}


def write_secondary_capture(linear_rgb: np.ndarray, path: str, description: str, patient: dict | None = None):
    """The picture (linear RGB, row 0 on top) as an 8-bit sRGB DICOM Secondary Capture."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid
    pixels = np.round(srgb_encode(np.asarray(linear_rgb, float)[..., :3]) * 255.0).astype(np.uint8)
    rows, columns = pixels.shape[:2]
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = SECONDARY_CAPTURE
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SpecificCharacterSet = "ISO_IR 192"
    ds.SOPClassUID, ds.SOPInstanceUID = SECONDARY_CAPTURE, meta.MediaStorageSOPInstanceUID
    for key in PATIENT_AND_STUDY:                       # type 2: present, empty unless carried over
        setattr(ds, key, "")
    ds.StudyInstanceUID = generate_uid()
    for key, value in (patient or {}).items():
        setattr(ds, key, value)
    now = dt.datetime.now()
    ds.SeriesInstanceUID, ds.SeriesNumber, ds.InstanceNumber = generate_uid(), 9001, 1
    ds.Modality, ds.ConversionType, ds.BurnedInAnnotation = "OT", "WSD", "NO"
    ds.ContentDate, ds.ContentTime = now.strftime("%Y%m%d"), now.strftime("%H%M%S")
    ds.SeriesDescription = description[:64]
    ds.Manufacturer, ds.SoftwareVersions = "PET/CT Fusion", "PET/CT Fusion for Blender"
    ds.SamplesPerPixel, ds.PhotometricInterpretation, ds.PlanarConfiguration = 3, "RGB", 0
    ds.Rows, ds.Columns = rows, columns
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 8, 8, 7, 0
    ds.PixelData = np.ascontiguousarray(pixels).tobytes()

    def verify(tmp):
        import pydicom
        back = pydicom.dcmread(tmp)
        if back.pixel_array.shape != (rows, columns, 3):
            raise ValueError("the Secondary Capture read back has another size")
    with safe_write.replacing(path, verify, "DICOM image") as tmp:
        ds.save_as(tmp, enforce_file_format=True)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
