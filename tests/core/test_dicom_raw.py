"""Uncompressed slices are read as raw bytes from the end of their files:
the values must be pydicom's to the bit (12 stored bits with garbage above them included),
and a file that does not end in its pixel data (trailing elements, a compressed syntax)
must still read, through pydicom."""
import glob
import os

import numpy as np
import pydicom
import pytest

from petct_fusion.addon.core import dicom_pixels, dicom_read, dicom_write, grid as grid_mod, phantom


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("raw") / "ct")
    ph = phantom.make_phantom(ct_spacing_mm=(6.0, 6.0, 6.0), pet_spacing_mm=(8.0, 8.0, 8.0))
    dicom_write.write_ct_series(ph.ct, folder, dicom_write.StudyInfo.new())
    return folder


def _load(folder):
    found = dicom_read.scan_folder(folder).series
    return dicom_read.drive(dicom_read.load_series_steps(found[0]))[0]


def _pydicom_volume(folder):
    """The reference: every slice decoded by pydicom, rescaled, in position order."""
    files = sorted(glob.glob(os.path.join(folder, "*.dcm")))
    ds = [pydicom.dcmread(f) for f in files]
    ds.sort(key=lambda d: float(d.ImagePositionPatient[2]))
    return np.stack([d.pixel_array.T * float(d.RescaleSlope) + float(d.RescaleIntercept) for d in ds], axis=2)


def _rewrite(folder, change):
    for f in sorted(glob.glob(os.path.join(folder, "*.dcm"))):
        ds = pydicom.dcmread(f)
        change(ds)
        ds.save_as(f, enforce_file_format=True)


def test_raw_reads_equal_pydicom_and_take_the_fast_path(series, monkeypatch):
    calls = []
    real = dicom_pixels._pixels
    monkeypatch.setattr(dicom_pixels, "_pixels", lambda *a: calls.append(a[0]) or real(*a))
    grid = _load(series)
    assert np.array_equal(grid.values, _pydicom_volume(series).astype(np.float32))
    assert len(calls) == 1          # only the first slice, to check the raw read against pydicom


@pytest.mark.parametrize("block_slices, threads", [(1, 1), (3, 2), (4, 3), (1000, 2)])
def test_blocks_transposed_on_worker_threads_fill_every_slice(series, monkeypatch, block_slices, threads):
    # Blocks of one slice, a block count that leaves a short last block, more workers than
    # a small block has rows to share, and one block larger than the series.
    monkeypatch.setattr(dicom_read, "BLOCK_SLICES", block_slices)
    monkeypatch.setattr(dicom_read, "TRANSPOSE_THREADS", threads)
    assert np.array_equal(_load(series).values, _pydicom_volume(series).astype(np.float32))


def test_a_cancelled_import_waits_for_its_workers_and_keeps_nothing(series, monkeypatch):
    monkeypatch.setattr(dicom_read, "BLOCK_SLICES", 2)
    found = dicom_read.scan_folder(series).series
    steps = dicom_read.load_series_steps(found[0])
    for _ in range(5):
        next(steps)
    steps.close()                      # the caller stops iterating: cancelled
    import threading
    assert not [t for t in threading.enumerate() if t.name.startswith("petct-slices")]


def test_a_failed_transposition_fails_the_import(series, monkeypatch):
    def broken(dest, source):
        raise MemoryError("no room")
    monkeypatch.setattr(dicom_read, "transpose_into", broken)
    with pytest.raises(MemoryError):
        _load(series)


@pytest.mark.parametrize("case", ["bits_stored_12", "trailing_padding", "implicit_vr", "rle_compressed"])
def test_other_encodings_read_as_pydicom_reads_them(series, tmp_path, case, monkeypatch):
    import shutil
    folder = str(tmp_path / case)
    shutil.copytree(series, folder)

    def change(ds):
        if case == "bits_stored_12":
            # 12 stored bits, signed; the words carry garbage above bit 11 that pydicom clears
            # and sign-extends: the raw read must do the same.
            px = np.clip(ds.pixel_array.astype(np.int32), -2048, 2047)
            words = (px.astype(np.uint16) & 0x0FFF) | 0x5000
            ds.BitsStored, ds.HighBit = 12, 11
            ds.PixelData = words.astype(np.uint16).tobytes()
        elif case == "trailing_padding":
            ds.add_new(0xFFFCFFFC, "OB", b"\0" * 8)     # DataSetTrailingPadding after the pixels
        elif case == "implicit_vr":
            ds.file_meta.TransferSyntaxUID = pydicom.uid.ImplicitVRLittleEndian
        else:
            ds.compress(pydicom.uid.RLELossless)          # pydicom's own RLE codec
    _rewrite(folder, change)
    expected = _pydicom_volume(folder).astype(np.float32)
    calls = []
    real = dicom_pixels._pixels
    monkeypatch.setattr(dicom_pixels, "_pixels", lambda *a: calls.append(a[0]) or real(*a))
    assert np.array_equal(_load(folder).values, expected)
    raw = case in ("bits_stored_12", "implicit_vr")       # the others: pydicom for every slice
    assert len(calls) == (1 if raw else len(os.listdir(folder)))
    if case == "bits_stored_12":     # pydicom's values are the 12-bit ones, garbage cleared
        assert np.array_equal(expected, np.clip(_pydicom_volume(series), -2048 - 1024, 2047 - 1024))


def test_the_volume_is_allocated_without_huge_page_advice_and_the_advice_restored():
    multiarray = getattr(getattr(np, "_core", None), "multiarray", None) or np.core.multiarray
    before = multiarray._set_madvise_hugepage(True)
    try:
        v = grid_mod.empty_volume((4, 5, 6))
        assert v.shape == (4, 5, 6) and v.dtype == np.float32
        assert multiarray._set_madvise_hugepage(True) is True      # still on after the call
    finally:
        multiarray._set_madvise_hugepage(before)


def test_the_plane_by_plane_transposition_is_a_transposition():
    rng = np.random.default_rng(1)
    block = rng.random((7, 45, 70)).astype(np.float32)
    dest = np.zeros((70, 45, 7), np.float32)
    grid_mod.transpose_into(dest, block)
    assert np.array_equal(dest, block.transpose(2, 1, 0))
    strided = rng.random((40, 33, 9)).astype(np.float32)[:, :, 2:7]   # a view, as the import passes
    dest = np.zeros((5, 33, 40), np.float32)
    grid_mod.transpose_into(dest, strided)
    assert np.array_equal(dest, strided.transpose(2, 1, 0))


@pytest.mark.parametrize("run", [1, 5, 32])
def test_uneven_stack_resampling_is_linear_between_the_neighbouring_slices(monkeypatch, run):
    # Runs of one new slice, of a few (runs that share old slices) and of all of them: each
    # new slice is (1 - w) * below + w * above (a matrix product rounds like the formula
    # within float32's precision), the first and last slices exactly the old ones.
    monkeypatch.setattr(dicom_read, "RESAMPLE_SLICES", run)
    rng = np.random.default_rng(3)
    values = rng.normal(0, 1000, (9, 5, 6)).astype(np.float32)
    offsets = np.array([0.0, 1.0, 2.5, 3.0, 5.0, 6.0])
    out, step = dicom_read.resample_uneven(values, offsets)
    assert step == 0.5 and out.shape == (9, 5, 13)
    new = np.linspace(0.0, 6.0, 13)
    for n, x in enumerate(new):
        k = min(int(np.searchsorted(offsets, x, side="right") - 1), len(offsets) - 2)
        w = (x - offsets[k]) / (offsets[k + 1] - offsets[k])
        expected = (1 - w) * values[:, :, k].astype(float) + w * values[:, :, k + 1]
        np.testing.assert_allclose(out[:, :, n], expected, rtol=0, atol=1e-6 * 4000)
    assert np.array_equal(out[:, :, 0], values[:, :, 0]) and np.array_equal(out[:, :, -1], values[:, :, -1])
