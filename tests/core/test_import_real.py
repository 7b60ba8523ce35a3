"""Import of the real scans in ../shared/data: geometry, units and formats."""
import glob
import os

import numpy as np
import pytest

from conftest import shared_data_path
from petct_fusion.addon.core import loaders


def _dicom_files(folder):
    import pydicom
    out = []
    for f in sorted(glob.glob(os.path.join(folder, "**", "*"), recursive=True)):
        if os.path.isfile(f):
            try:
                out.append(pydicom.dcmread(f))
            except pydicom.errors.InvalidDicomError:
                pass
    return out


def _header_corners_mm(datasets):
    """First and last voxel centres straight from the headers (no import code involved)."""
    iop = np.array([float(v) for v in datasets[0].ImageOrientationPatient])
    normal = np.cross(iop[:3], iop[3:])
    ipp = sorted((np.array([float(v) for v in d.ImagePositionPatient]) for d in datasets),
                 key=lambda p: p @ normal)
    d = datasets[0]
    row_sp, col_sp = (float(v) for v in d.PixelSpacing)
    last = ipp[-1] + (d.Columns - 1) * col_sp * iop[:3] + (d.Rows - 1) * row_sp * iop[3:]
    return ipp[0], last


@pytest.mark.parametrize("modality, folder", [("ct", "CT"), ("pet", "PET")])
def test_ibsi_first_and_last_voxel_centres_match_headers(modality, folder):
    path = shared_data_path("ibsi_sts001_petct_mr", "dicom", folder, "image")
    grid, _ = loaders.load_volume(path, modality)
    first, last = _header_corners_mm(_dicom_files(path))
    n = np.array(grid.shape) - 1
    assert np.abs(grid.index_to_world([0, 0, 0]) * 1e3 - first).max() < 0.1
    assert np.abs(grid.index_to_world(n) * 1e3 - last).max() < 0.1


@pytest.mark.parametrize("modality, name", [("ct", "CT"), ("pet", "PET")])
def test_ibsi_dicom_and_nifti_agree(modality, name):
    dcm, _ = loaders.load_volume(shared_data_path("ibsi_sts001_petct_mr", "dicom", name, "image"), modality)
    nii, _ = loaders.load_volume(shared_data_path("ibsi_sts001_petct_mr", "nifti", f"{name}_image.nii.gz"),
                                 modality)
    assert dcm.shape == nii.shape
    corners_mm = np.abs(dcm.corners_world() - nii.corners_world()) * 1e3
    assert corners_mm.max() < 0.1
    if modality == "ct":
        np.testing.assert_allclose(dcm.values, nii.values, atol=0.5)
    else:
        np.testing.assert_allclose(dcm.values, nii.values, rtol=1e-3, atol=1e-3)


def _rtstruct_centroid_mm(path):
    """Centroid of the region the RTSTRUCT's closed planar contours enclose (shoelace per
    contour, weighted by area; every contour stands for one slice of equal thickness)."""
    import pydicom
    ds = pydicom.dcmread(path)
    total, moment = 0.0, np.zeros(3)
    for contour in ds.ROIContourSequence[0].ContourSequence:
        pts = np.array(contour.ContourData, float).reshape(-1, 3)
        x, y = pts[:, 0], pts[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        area = cross.sum() / 2
        if abs(area) < 1e-9:
            continue
        cx = ((x + xn) * cross).sum() / (6 * area)
        cy = ((y + yn) * cross).sum() / (6 * area)
        total += abs(area)
        moment += abs(area) * np.array([cx, cy, pts[0, 2]])
    return moment / total


def test_ibsi_tumour_mask_centroid_agrees_between_rtstruct_and_nifti_mask():
    nii_mask, _ = loaders.load_volume(shared_data_path("ibsi_sts001_petct_mr", "nifti", "CT_mask.nii.gz"), "ct")
    dcm_ct, _ = loaders.load_volume(shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "image"), "ct")
    ijk = np.argwhere(nii_mask.values > 0.5)
    assert len(ijk) > 100
    centroid_nii_mm = nii_mask.index_to_world(ijk.mean(axis=0)) * 1e3
    centroid_dcm_grid_mm = dcm_ct.index_to_world(ijk.mean(axis=0)) * 1e3  # same voxels, DICOM grid
    assert np.linalg.norm(centroid_nii_mm - centroid_dcm_grid_mm) < 0.1
    rs = glob.glob(os.path.join(shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "mask"), "*"))[0]
    assert np.linalg.norm(_rtstruct_centroid_mm(rs) - centroid_nii_mm) < 0.5


def test_gantry_tilt_places_every_slice_and_reports_uneven_steps():
    path = shared_data_path("ct_gantry_tilt_ge")
    grid, notes = loaders.load_volume(path, "ct")
    text = " ".join(notes)
    assert "gantry tilt 18.5 deg" in text and "uneven slice spacing" in text
    datasets = _dicom_files(path)
    iop = np.array([float(v) for v in datasets[0].ImageOrientationPatient])
    normal = np.cross(iop[:3], iop[3:])
    datasets.sort(key=lambda d: np.array([float(v) for v in d.ImagePositionPatient]) @ normal)
    ipp = np.array([[float(v) for v in d.ImagePositionPatient] for d in datasets])
    step = grid.affine[:3, 2] * 1e3
    origin = grid.affine[:3, 3] * 1e3
    for p in ipp:  # each original slice lies on the grid's slice axis, at its own offset
        k = (p - origin) @ step / (step @ step)
        assert np.linalg.norm(origin + k * step - p) < 0.1
    # The in-plane axes keep the tilted orientation; the first and last slices are exact.
    np.testing.assert_allclose(grid.affine[:3, 1] / np.linalg.norm(grid.affine[:3, 1]), iop[3:], atol=1e-6)
    for d, k in ((datasets[0], 0), (datasets[-1], grid.shape[2] - 1)):
        hu = d.pixel_array.astype(float) * float(d.RescaleSlope) + float(d.RescaleIntercept)
        if "PixelPaddingValue" in d:  # outside the scanned field: empty space
            hu[d.pixel_array == d.PixelPaddingValue] = -1000.0
        np.testing.assert_allclose(grid.values[:, :, k], hu.T, atol=1e-3)


def test_nema_pet_per_slice_rescale_is_applied():
    path = shared_data_path("nema_iec_phantom_pet")
    grid, notes = loaders.load_volume(path, "pet")
    assert grid.units != "SUVbw" and any("kept in" in n for n in notes)  # no Units tag: no SUV
    datasets = _dicom_files(path)  # each slice carries its own RescaleSlope (here all equal)
    zs = grid.index_to_world(np.c_[np.zeros(grid.shape[2]), np.zeros(grid.shape[2]), np.arange(grid.shape[2])])[:, 2]
    for d in datasets[::10]:
        direct = d.pixel_array.astype(float) * float(d.RescaleSlope) + float(getattr(d, "RescaleIntercept", 0))
        k = int(np.argmin(np.abs(zs * 1e3 - float(d.ImagePositionPatient[2]))))
        assert grid.values[:, :, k].mean() == pytest.approx(direct.mean(), rel=1e-5)


def test_headsq_nrrd_detached_header_imports_with_spacing():
    grid, notes = loaders.load_volume(shared_data_path("vtk_headsq_ct", "headsq", "quarter.nhdr"), "ct")
    assert grid.shape == (64, 64, 93)
    np.testing.assert_allclose(grid.spacing_mm, [3.2, 3.2, 1.5])
    assert grid.values.min() == 0 and grid.values.max() == 3926
    assert any("no patient orientation" in n for n in notes)


def test_totalsegmentator_nifti_imports_ras_to_lps():
    grid, _ = loaders.load_volume(shared_data_path("totalsegmentator_ct", "example_ct.nii.gz"), "ct")
    assert grid.shape == (122, 101, 112)
    np.testing.assert_allclose(grid.spacing_mm, [3, 3, 3], atol=1e-3)
    import nibabel as nib
    ras = nib.load(shared_data_path("totalsegmentator_ct", "example_ct.nii.gz")).affine
    np.testing.assert_allclose(grid.affine[:2] * 1e3, -ras[:2], atol=1e-4)


def test_totalsegmentator_jpeg2000_dicom_decodes_with_the_bundled_decoder():
    import pydicom
    path = shared_data_path("totalsegmentator_ct", "example_ct_dicom")
    first = sorted(glob.glob(os.path.join(path, "**", "*"), recursive=True))
    syntax = next(pydicom.dcmread(f, stop_before_pixels=True).file_meta.TransferSyntaxUID
                  for f in first if os.path.isfile(f) and not f.endswith((".md", "LICENSE")))
    assert "JPEG 2000" in syntax.name
    grid, _ = loaders.load_volume(path, "ct")
    assert grid.shape == (512, 512, 20)
    np.testing.assert_allclose(grid.spacing_mm, [0.9765625, 0.9765625, 2.0], atol=1e-4)
    assert grid.values.min() >= -1100 and 1000 < grid.values.max() < 4000  # HU of a body CT
    assert -1000 < np.median(grid.values) < 200


def test_compressed_syntax_without_decoder_is_refused_by_name(tmp_path, monkeypatch):
    """Without the decoder (its plugin not installed), the message names the transfer syntax."""
    import shutil
    from petct_fusion.addon.core.errors import InputError
    src = shared_data_path("totalsegmentator_ct", "example_ct_dicom")
    for f in sorted(f for f in glob.glob(os.path.join(src, "*")) if os.path.isfile(f))[:3]:
        shutil.copy(f, tmp_path)
    import pydicom.pixels.decoders.base as base
    real = base.Decoder.as_array
    def no_decoder(self, *a, **k):
        raise RuntimeError("Unable to decompress: no plugins available")
    monkeypatch.setattr(base.Decoder, "as_array", no_decoder)
    monkeypatch.setattr(base.Decoder, "is_available", property(lambda self: False))
    with pytest.raises(InputError, match="JPEG 2000.*no decoder bundled here"):
        loaders.load_volume(str(tmp_path), "ct")
    monkeypatch.setattr(base.Decoder, "as_array", real)
