"""The command line: help, one-line errors, and import/render through a real process."""
import json
import os

import pytest

from conftest import run_python

COMMANDS = ["demo", "import", "render", "look", "batch"]


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help(command):
    proc = run_python(["-m", "petct_fusion", *([command] if command else []), "--help"])
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout


@pytest.mark.parametrize("args, fragment", [
    (["render"], "required"),
    (["render", "x.blend", "--out", "a.png", "--engine", "povray"], "invalid choice"),
    (["render", "missing.blend", "--out", "a.png"], "no such .blend file"),
    (["import", "--ct", "/nonexistent/ct", "--out", "x.blend"], "does not exist"),
    (["import", "--ct", ".", "--out", "x.txt"], ".blend"),
    (["demo", "--size", "0", "10"], "between 1 and"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_input_gives_one_line_and_nonzero_exit(args, fragment, tmp_path):
    proc = run_python(["-m", "petct_fusion", *args])
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "vulkan" not in ln.lower()
             and not ln.startswith(("Error: Not freed", "Color management"))]
    assert len(lines) == 1, proc.stderr
    assert fragment in lines[0] and "Traceback" not in proc.stderr


def test_import_then_render_reference_and_cycles(blender, tmp_path):
    from petct_fusion.addon.core import dicom_write, phantom
    ph = phantom.make_phantom(ct_spacing_mm=(5, 5, 5), pet_spacing_mm=(10, 10, 10), noise=False)
    info = dicom_write.StudyInfo.new()
    dicom_write.write_ct_series(ph.ct, str(tmp_path / "ct"), info)
    dicom_write.write_pet_series(ph.pet, str(tmp_path / "pet"), info)
    blend = str(tmp_path / "study.blend")
    proc = run_python(["-m", "petct_fusion", "import", "--ct", str(tmp_path / "ct"),
                       "--pet", str(tmp_path / "pet"), "--out", blend])
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1])["grids"] == {"ct": list(ph.ct.shape),
                                                                         "pet": list(ph.pet.shape)}
    logged = proc.stderr + proc.stdout
    assert dicom_write.PATIENT_NAME.split("^")[0] not in logged and dicom_write.PATIENT_ID not in logged
    assert not [f for f in os.listdir(tmp_path) if "DOE" in f or dicom_write.PATIENT_ID in f]
    for engine in ("reference", "cycles"):
        out = str(tmp_path / f"{engine}.png")
        proc = run_python(["-m", "petct_fusion", "render", blend, "--out", out, "--engine", engine,
                           "--size", "32", "24", "--samples", "2"])
        assert proc.returncode == 0, proc.stderr
        assert os.path.getsize(out) > 100
        assert json.loads(proc.stdout.strip().splitlines()[-1])["size"] == [32, 24]
    # A MIP: engine auto takes the preview, the first engine that draws it; Cycles refuses it.
    out = str(tmp_path / "mip.npy")
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", out, "--projection", "mip", "--size", "32", "24"])
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (record["engine"], record["projection"]) == ("preview", "mip") and "engine auto: preview" in proc.stderr
    import numpy as np
    mip = np.load(out)
    assert mip.shape == (24, 32, 3) and mip.max() > 0.05 and np.isfinite(mip).all()
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", str(tmp_path / "no.png"), "--engine", "cycles",
                       "--projection", "mip", "--size", "32", "24"])
    assert proc.returncode != 0 and not os.path.exists(tmp_path / "no.png")
    assert "the mip projection is drawn by --engine preview or reference only" in proc.stderr and "Traceback" not in proc.stderr
    # An exact anterior view of the PET: one pixel per voxel column (x across, z up), the MIP numpy's max.
    out = str(tmp_path / "fit.npy")
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", out, "--view", "anterior", "--fit", "pet",
                       "--projection", "mip", "--engine", "reference"])
    assert proc.returncode == 0, proc.stderr
    nx, _ny, nz = ph.pet.shape
    assert np.load(out).shape == (nz, nx, 3) and json.loads(proc.stdout.strip().splitlines()[-1])["size"] == [nx, nz]
    # A thin MIP slab: three voxel planes of the PET, from the front; numpy's max over those planes.
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from helpers import ColumnView
    pet = study.study_grids(study.find_study(commands.open_blend(blend)))["pet"]
    middle = pet.shape[1] // 2
    centre_mm = pet.index_to_world([0, middle, 0]) * 1e3
    spacing_mm = float(pet.spacing_mm[1])
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", out, "--view", "anterior", "--fit", "pet",
                       "--projection", "mip", "--engine", "reference", "--window", "pet", "0", "20",
                       "--fusion-ratio", "1", "--lut", "pet", "grayscale",
                       "--slab", str(2 * spacing_mm), "--slab-centre", *map(str, centre_mm)])
    assert proc.returncode == 0, proc.stderr
    expect = ColumnView(pet, "anterior").image_of(pet.values[:, middle - 1:middle + 2], np.max)
    # Within 1e-4: the scene camera holds float32 (its rays ~1e-8 m off the columns).
    np.testing.assert_allclose(np.load(out)[..., 0], np.clip(expect / 20.0, 0, 1), atol=1e-4)
    # A DICOM Secondary Capture: no patient data unless --keep-patient names the source series.
    import pydicom
    for name, extra in (("plain.dcm", []), ("filed.dcm", ["--keep-patient", str(tmp_path / "ct")])):
        proc = run_python(["-m", "petct_fusion", "render", blend, "--out", str(tmp_path / name), "--engine", "preview",
                           "--size", "16", "12", *extra])
        assert proc.returncode == 0, proc.stderr
        assert dicom_write.PATIENT_NAME.split("^")[0] not in proc.stderr + proc.stdout
    plain, filed = (pydicom.dcmread(tmp_path / n) for n in ("plain.dcm", "filed.dcm"))
    assert plain.SOPClassUID == "1.2.840.10008.5.1.4.1.1.7" and plain.pixel_array.shape == (12, 16, 3)
    assert str(plain.PatientName) == "" and plain.PatientID == "" and b"DOE" not in (tmp_path / "plain.dcm").read_bytes()
    assert str(filed.PatientName) == dicom_write.PATIENT_NAME and filed.StudyInstanceUID == info.study_uid
    os.makedirs(tmp_path / "other")
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", str(tmp_path / "no.dcm"), "--engine", "preview",
                       "--size", "16", "12", "--keep-patient", str(tmp_path / "other")])
    assert proc.returncode != 0 and "holds none of this study's series" in proc.stderr
    assert not os.path.exists(tmp_path / "no.dcm")
    proc = run_python(["-m", "petct_fusion", "render", blend, "--out", str(tmp_path / "x.png"), "--view", "anterior",
                       "--fit", "pet", "--size", "8", "8"])
    assert proc.returncode != 0 and "--size is refused with --fit" in proc.stderr and "Traceback" not in proc.stderr


def test_blender_cli_command_handler_runs_the_same_main(blender, capsys):
    from petct_fusion.addon.cli import blender_cli_command
    assert blender_cli_command(["render", "--help"]) == 0
    assert "usage:" in capsys.readouterr().out


def test_import_list_and_choose_a_series(tmp_path):
    from petct_fusion.addon.core import dicom_write, phantom
    ph = phantom.make_phantom(ct_spacing_mm=(8, 8, 8), pet_spacing_mm=(16, 16, 16), noise=False)
    info = dicom_write.StudyInfo.new()
    dicom_write.write_ct_series(ph.ct, str(tmp_path / "mixed" / "a"), info)
    dicom_write.write_pet_series(ph.pet, str(tmp_path / "mixed" / "b"), info)
    proc = run_python(["-m", "petct_fusion", "import", "--ct", str(tmp_path / "mixed"), "--list"])
    assert proc.returncode == 0, proc.stderr
    listing = json.loads(proc.stdout.strip().splitlines()[-1])["ct"]["series"]
    assert sorted(s["modality"] for s in listing) == ["ct", "pet"]
    ct_id = next(s["id"] for s in listing if s["modality"] == "ct")
    blend = str(tmp_path / "s.blend")
    proc = run_python(["-m", "petct_fusion", "import", "--ct", str(tmp_path / "mixed"), "--ct-series", ct_id[:6],
                       "--pet", str(tmp_path / "mixed"), "--out", blend])
    assert proc.returncode == 0, proc.stderr
    proc = run_python(["-m", "petct_fusion", "import", "--ct", str(tmp_path / "mixed"), "--ct-series", "zzzz",
                       "--out", blend])
    assert proc.returncode == 1 and "matches 0 series" in proc.stderr
    # --pixels area: each pixel the mean of 4x4 centres (the reference), written as .npy
    point, area = str(tmp_path / "point.npy"), str(tmp_path / "area.npy")
    for out, size, pixels in ((point, ("128", "96"), "point"), (area, ("32", "24"), "area")):
        proc = run_python(["-m", "petct_fusion", "render", blend, "--out", out, "--engine", "reference",
                           "--size", *size, "--pixels", pixels])
        assert proc.returncode == 0, proc.stderr
        assert json.loads(proc.stdout.strip().splitlines()[-1])["pixels"] == pixels
    import numpy as np
    fine = np.load(point)
    np.testing.assert_allclose(np.load(area), fine.reshape(24, 4, 32, 4, 3).mean(axis=(1, 3)), atol=1e-5)
