"""Formats written from the phantom: enhanced multi-frame DICOM."""
import numpy as np

from petct_fusion.addon.core import dicom_write, loaders, phantom


def test_enhanced_multiframe_ct_matches_the_single_frame_series(tmp_path):
    ph = phantom.make_phantom(ct_spacing_mm=(6, 6, 6), pet_spacing_mm=(12, 12, 12))
    info = dicom_write.StudyInfo.new()
    dicom_write.write_ct_series(ph.ct, str(tmp_path / "single"), info)
    dicom_write.write_enhanced_ct(ph.ct, str(tmp_path / "multi" / "ct.dcm"), info)
    single, _ = loaders.load_volume(str(tmp_path / "single"), "ct")
    multi, notes = loaders.load_volume(str(tmp_path / "multi"), "ct")
    assert any("multi-frame" in n for n in notes)
    assert multi.shape == single.shape
    np.testing.assert_allclose(multi.affine, single.affine, atol=1e-9)
    np.testing.assert_array_equal(multi.values, single.values)


def test_pixel_padding_becomes_empty_space(tmp_path):
    import pydicom
    ph = phantom.make_phantom(ct_spacing_mm=(8, 8, 8), pet_spacing_mm=(16, 16, 16), noise=False)
    files = dicom_write.write_ct_series(ph.ct, str(tmp_path / "ct"), dicom_write.StudyInfo.new())
    for f in files:  # mark the first row as padding, as scanners do outside the field
        ds = pydicom.dcmread(f)
        px = ds.pixel_array.copy()
        px[0, :] = -2000
        ds.PixelData = px.tobytes()
        ds.add_new(0x00280120, "SS", -2000)  # PixelPaddingValue, signed like the pixels
        ds.save_as(f)
    grid, notes = loaders.load_volume(str(tmp_path / "ct"), "ct")
    assert any("padding" in n for n in notes)
    np.testing.assert_array_equal(grid.values[:, 0, :], -1000.0)
