"""A corpus of broken studies built from the real files: each import gives a clear message
naming the problem (or imports with a note), never crashes, and writes nothing on failure.
Plus a bounded fuzz test over mutated headers of a real series."""
import glob
import os
import shutil

import numpy as np
import pytest

from conftest import shared_data_path  # noqa: F401
from helpers import N_SLICES, copy_series, ct_files, edit  # noqa: F401

def sorted_by_position(files):
    import pydicom
    return sorted(files, key=lambda f: float(pydicom.dcmread(f, stop_before_pixels=True).ImagePositionPatient[2]))


# Each builder makes a study under `d` and returns (ct path, expected message fragment or
# None for "imports, with this note fragment", note fragment).
def b_truncated(d):
    fs = copy_series(d)
    with open(fs[3], "r+b") as fh:
        fh.truncate(os.path.getsize(fs[3]) // 2)
    return d, "pixel data unreadable", None


def b_zero_length(d):
    copy_series(d)
    open(os.path.join(d, "empty.dcm"), "w").close()
    return d, None, "skipped"


def b_junk_beside(d):
    copy_series(d)
    for name, data in (("notes.txt", b"hello"), ("thumbs.db", os.urandom(500)), ("DICOMDIR.bak", b"\0" * 300)):
        with open(os.path.join(d, name), "wb") as fh:
            fh.write(data)
    return d, None, "skipped 3 file(s)"


def b_missing_slice(d):
    fs = sorted_by_position(copy_series(d))
    os.remove(fs[4])
    return d, None, "slices may be missing"


def b_duplicated_slice(d):
    fs = copy_series(d)
    shutil.copy(fs[2], os.path.join(d, "copy_of_slice.dcm"))
    return d, None, "duplicated"


def b_same_position_two_instances(d):
    import pydicom
    fs = copy_series(d)
    other = pydicom.dcmread(fs[1]).ImagePositionPatient
    edit(fs[2], ImagePositionPatient=other)
    return d, "two different slices at one position", None


def b_two_series(d):
    import pydicom
    copy_series(os.path.join(d, "a"))
    fs = copy_series(os.path.join(d, "b"), n=4)
    uid = pydicom.uid.generate_uid()
    for f in fs:
        edit(f, SeriesInstanceUID=uid)
    return d, None, "several CT series"


def b_mixed_orientation(d):
    fs = copy_series(d)
    edit(fs[5], ImageOrientationPatient=[0, 1, 0, 0, 0, -1])
    return d, "different orientations", None


def b_inconsistent_spacing(d):
    fs = copy_series(d)
    edit(fs[2], PixelSpacing=[0.5, 0.5])
    return d, "inconsistent PixelSpacing", None


def b_single_slice(d):
    copy_series(d, n=1)
    return d, None, "single slice"


def b_huge_dimensions(d):
    fs = copy_series(d)
    for f in fs:
        edit(f, Rows=60000, Columns=60000)
    return d, "implausible image size", None


def b_rows_mismatch(d):
    fs = copy_series(d)
    edit(fs[0], Rows=100)
    return d, "differ in size", None


def b_traversal_description(d):
    fs = copy_series(d)
    for f in fs:
        edit(f, SeriesDescription="../../x\x07")
    return d, None, "CT"


def b_unreadable(d):
    copy_series(d)
    os.symlink(os.path.join(d, "does-not-exist"), os.path.join(d, "dangling.dcm"))
    return d, None, "unreadable"


def b_empty_folder(d):
    os.makedirs(d)
    return d, "holds no files", None


def b_nonexistent(d):
    return os.path.join(d, "nothing-here"), "does not exist", None


def b_only_rtstruct(d):
    os.makedirs(d)
    for f in glob.glob(os.path.join(shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "mask"), "**", "*"), recursive=True):
        if os.path.isfile(f):
            shutil.copy(f, d)
    return d, "no DICOM image series", None


def b_pet_as_ct(d):
    os.makedirs(d)
    for f in sorted(glob.glob(os.path.join(shared_data_path("ibsi_sts001_petct_mr", "dicom", "PET", "image"), "*")))[:4]:
        shutil.copy(f, d)
    return d, "no CT series found", None


def b_no_pixel_data(d):
    fs = copy_series(d)
    edit(fs[3], PixelData=None)
    return d, "no pixel data", None


def b_no_position(d):
    fs = copy_series(d)
    edit(fs[3], ImagePositionPatient=None)
    return d, None, "skipped"


def b_no_pixel_spacing(d):
    fs = copy_series(d)
    for f in fs:
        edit(f, PixelSpacing=None)
    return d, "PixelSpacing is missing", None


def b_bad_rescale(d):
    fs = copy_series(d)
    edit(fs[1], RescaleSlope="0")
    return d, "RescaleSlope", None


def b_degenerate_orientation(d):
    fs = copy_series(d)
    for f in fs:
        edit(f, ImageOrientationPatient=[0, 0, 0, 0, 0, 0])
    return d, "ImageOrientationPatient", None


def b_garbled_orientation(d):
    fs = copy_series(d)
    for f in fs:
        edit(f, ImageOrientationPatient=[1, 0, 0])
    return d, "ImageOrientationPatient", None


def b_positions_off_line(d):
    import pydicom
    fs = sorted_by_position(copy_series(d))
    p = [float(v) for v in pydicom.dcmread(fs[4]).ImagePositionPatient]
    edit(fs[4], ImagePositionPatient=[p[0] + 25, p[1], p[2]])
    return d, "do not lie on one line", None


def b_nifti_nan(d):
    import nibabel as nib
    os.makedirs(d)
    vol = np.zeros((10, 12, 6), np.float32)
    vol[2:5, 3:6, 1:3] = 300
    vol[0, 0, 0], vol[1, 1, 1] = np.nan, np.inf
    path = os.path.join(d, "nan.nii.gz")
    nib.save(nib.Nifti1Image(vol, np.diag([1.0, 1, 2, 1])), path)
    return path, None, "NaN/infinite voxels"


def b_nifti_truncated(d):
    os.makedirs(d)
    src = shared_data_path("ibsi_sts001_petct_mr", "nifti", "CT_image.nii.gz")
    path = os.path.join(d, "cut.nii.gz")
    with open(src, "rb") as fh, open(path, "wb") as out:
        out.write(fh.read()[:20000])
    return path, "cannot read", None


def b_nifti_zero_length(d):
    os.makedirs(d)
    path = os.path.join(d, "zero.nii")
    open(path, "w").close()
    return path, "cannot read NIfTI", None


def b_nifti_4d(d):
    import nibabel as nib
    os.makedirs(d)
    path = os.path.join(d, "four.nii.gz")
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4, 3), np.float32), np.eye(4)), path)
    return path, "3 volumes", None


def b_nifti_huge_header(d):
    import nibabel as nib
    os.makedirs(d)
    path = os.path.join(d, "huge.nii")
    img = nib.Nifti1Image(np.zeros((4, 4, 4), np.int16), np.eye(4))
    img.header.set_data_shape((30000, 30000, 30000))
    with open(path, "wb") as fh:
        fh.write(img.header.binaryblock + b"\0" * 4 + np.zeros(64, np.int16).tobytes())
    return path, "more than the memory budget", None


def b_nrrd_missing_data(d):
    os.makedirs(d)
    path = os.path.join(d, "head.nhdr")
    with open(path, "w") as fh:
        fh.write("NRRD0004\ndimension: 3\nsizes: 4 4 2\ntype: short\nencoding: raw\nendian: little\n"
                 "data file: slice.%d 1 2 1\n")
    return path, "cannot read NRRD data file", None


def b_nrrd_truncated(d):
    os.makedirs(d)
    src = shared_data_path("vtk_headsq_ct", "headsq")
    for f in os.listdir(src):
        shutil.copy(os.path.join(src, f), d)
    with open(os.path.join(d, "quarter.40"), "r+b") as fh:
        fh.truncate(100)
    return os.path.join(d, "quarter.nhdr"), "truncated", None


def b_nrrd_bad_type(d):
    os.makedirs(d)
    path = os.path.join(d, "x.nhdr")
    with open(path, "w") as fh:
        fh.write("NRRD0004\ndimension: 3\nsizes: 2 2 2\ntype: block\nblock size: 3\nencoding: raw\n"
                 "data file: x.%d 1 2 1\n")
    for i in (1, 2):
        open(os.path.join(d, f"x.{i}"), "wb").write(b"\0" * 12)
    return path, "not supported", None


BUILDERS = {name[2:]: fn for name, fn in sorted(globals().items()) if name.startswith("b_")}


def test_corpus_is_large_enough():
    assert len(BUILDERS) >= 30


@pytest.mark.parametrize("case", sorted(BUILDERS))
def test_broken_study(case, tmp_path, capsys, blender):
    from petct_fusion.addon import cli
    src = str(tmp_path / "study")
    ct, error, note = BUILDERS[case](src)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    blend = str(out_dir / "s.blend")
    code = cli.main(["import", "--ct", ct, "--out", blend])
    captured = capsys.readouterr()
    if error:
        assert code != 0
        lines = [ln for ln in captured.err.splitlines() if ln.startswith("petct_fusion:")]
        assert len(lines) == 1, captured.err
        assert error in lines[0], lines[0]
        assert "internal error" not in lines[0]
        assert os.listdir(out_dir) == []  # nothing written on failure
    else:
        assert code == 0, captured.err
        assert note in captured.err, captured.err
        assert sorted(os.listdir(out_dir)) == ["s.blend", "s.vdb"]
    # Whatever the headers say, nothing is written outside the output folder.
    assert not os.path.exists(tmp_path.parent / "x")


def test_operator_failure_leaves_the_scene_unchanged(blender, empty_scene, tmp_path):
    bpy = blender
    cube = bpy.data.objects.new("keep-me", None)
    empty_scene.collection.objects.link(cube)
    before = sorted(o.name for o in bpy.data.objects)
    with pytest.raises(RuntimeError, match="does not exist"):  # the operator's error report
        bpy.ops.petct.import_study(directory=str(tmp_path / "missing"))
    assert sorted(o.name for o in bpy.data.objects) == before
    assert not list(tmp_path.iterdir())


@pytest.mark.filterwarnings("ignore::UserWarning")  # pydicom warns about the garbage we store
def test_fuzzed_headers_never_raise_anything_but_input_errors(tmp_path):
    """Bounded fuzz: 60 mutations of real headers; each import succeeds or says why."""
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    rng = np.random.default_rng(1234)
    keywords = ["ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing", "Rows", "Columns",
                "RescaleSlope", "RescaleIntercept", "SliceThickness", "SeriesInstanceUID", "Modality",
                "BitsAllocated", "PixelRepresentation", "SamplesPerPixel", "PhotometricInterpretation",
                "SOPInstanceUID", "WindowCenter", "WindowWidth"]
    garbage = [None, "", "abc", "1\\2", "-1", "0", "1e309", "nan", "65535", [1, 2], [0] * 6, "../../x"]
    base = copy_series(str(tmp_path / "base"), n=4)
    outcomes = {"ok": 0, "input_error": 0}
    for trial in range(60):
        d = tmp_path / f"t{trial}"
        d.mkdir()
        files = [shutil.copy(f, d) for f in base]
        for f in rng.choice(files, size=int(rng.integers(1, len(files) + 1)), replace=False):
            kw = str(rng.choice(keywords))
            value = garbage[int(rng.integers(len(garbage)))]
            try:
                edit(f, **{kw: value})
            except (ValueError, TypeError, OverflowError, AttributeError, KeyError, OSError):
                continue  # pydicom refuses to store that value: not a file we can make
        try:
            loaders.load_volume(str(d), "ct")
            outcomes["ok"] += 1
        except InputError:
            outcomes["input_error"] += 1
    assert outcomes["input_error"] > 0 and sum(outcomes.values()) == 60


def test_operator_imports_a_chosen_series_and_a_load_can_be_cancelled(blender, empty_scene, tmp_path):
    from petct_fusion.addon.core import loaders
    bpy = blender
    folder = tmp_path / "ct"
    copy_series(str(folder))
    listing = loaders.list_series(str(folder))["series"]
    res = bpy.ops.petct.import_study(directory=str(folder), ct_series=listing[0]["id"])
    assert res == {"FINISHED"}
    assert any(o.type == "VOLUME" and o.petct.is_study for o in bpy.data.objects)
    # Cancelling = no longer iterating: after two slices, closing the generator keeps nothing.
    steps = loaders.load_volume_steps(str(folder), "ct")
    assert 0 < next(steps) < next(steps) < 1
    steps.close()
