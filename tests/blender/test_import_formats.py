"""Formats written from the phantom: enhanced multi-frame DICOM."""
import numpy as np
import pytest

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


def _write_tiff(path, planes_ji, fmt):
    import OpenImageIO as oiio
    out = oiio.ImageOutput.create(path)
    specs = [oiio.ImageSpec(p.shape[1], p.shape[0], 1, fmt) for p in planes_ji]
    if len(planes_ji) > 1:
        assert out.open(path, specs)
        for k, p in enumerate(planes_ji):
            if k:
                out.open(path, specs[k], "AppendSubimage")
            out.write_image(np.ascontiguousarray(p[:, :, None]))  # (height, width, channels)
    else:
        out.open(path, specs[0])
        out.write_image(np.ascontiguousarray(planes_ji[0][:, :, None]))
    out.close()


def test_tiff_stack_folder_and_multipage_with_given_spacing(blender, tmp_path):
    import OpenImageIO as oiio
    from petct_fusion.addon.core.errors import InputError
    rng = np.random.default_rng(0)
    vol = rng.integers(0, 4000, size=(9, 7, 12)).astype(np.uint16)  # [i, j, k]
    folder = tmp_path / "stack"
    folder.mkdir()
    for k in range(vol.shape[2]):  # names that sort wrongly as text: s1, s10, s11, s2 ...
        _write_tiff(str(folder / f"s{k + 1}.tif"), [vol[:, :, k].T], oiio.UINT16)
    grid, notes = loaders.load_volume(str(folder), "ct", spacing_mm=(0.5, 0.6, 2.0))
    np.testing.assert_allclose(grid.values, vol, atol=0.05)
    np.testing.assert_allclose(grid.spacing_mm, [0.5, 0.6, 2.0])
    assert any("no patient position" in n for n in notes)
    multi = tmp_path / "multi.tiff"
    _write_tiff(str(multi), [vol[:, :, k].T for k in range(vol.shape[2])], oiio.UINT16)
    grid2, _ = loaders.load_volume(str(multi), "ct", spacing_mm=(1, 1, 1))
    np.testing.assert_allclose(grid2.values, vol, atol=0.05)
    with pytest.raises(InputError, match="--spacing"):
        loaders.load_volume(str(folder), "ct")
