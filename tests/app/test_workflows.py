"""Blender's own workflows around a study in the real application, as a new user meets them:
see tests/app/scripts/workflows.py for what each step does."""
import os

import numpy as np
import pytest

from appkit import OUT, shared

SIZE = ("96", "72")


@pytest.fixture(scope="module")
def workflows(app):
    study = shared("ibsi_sts001_petct_mr", "dicom")
    folder = os.path.join(OUT, "workflows_inputs")
    os.makedirs(os.path.join(folder, "empty"), exist_ok=True)
    picture = os.path.join(folder, "picture.png")
    with open(picture, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + bytes(200))
    result = app.script("workflows", args=[study, picture, os.path.join(folder, "empty")], timeout=900,
                        env={"PETCT_APP_WATCHDOG_S": "600"})
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    return result


def _linear(app, blend, engine):
    path = os.path.join(OUT, "workflows", f"cli_{engine}.npy")
    proc = app.blender_cli("render", blend, "--out", path, "--engine", engine, "--size", *SIZE)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return np.load(path)




def test_file_import_takes_the_folder_s_ct_pet_mr_and_segmentations(workflows):
    assert workflows["startup"]["file"] == "" and "Cube" in workflows["startup"]["objects"]
    assert workflows["file_browser_opened"]
    menus = workflows["series_menus"]
    assert "PET #1, 59 slices, 41x43" in menus["pet"] and "CT #2, 59 slices, 198x202" in menus["ct"]
    assert any(label.startswith("MR #") for label in menus["mr"]) and "None" in menus["pet"]
    assert len(workflows["browser_listing"]["segmentations"]) == 3
    done = workflows["imported"]
    assert done["grids"] == ["ct", "mr", "pet"] and len(done["segments"]) == 3
    assert done["camera"] == "PETCT Camera" and done["startup_objects_kept"]
    assert done["view_to_study_m"] < 0.05 and done["view_distance_m"] < 1.5      # the viewport framed on it
    assert done["pet_directory_remembered"] == ""


def test_f12_with_eevee_renders_what_render_eevee_renders(app, workflows):
    """F12 in the user's scene (the default cube and light still in it, 8 samples as the user
    set them) against `render --engine eevee` of the same file: the same volume settings
    from the data; the bound is the one EEVEE meets against the reference (0.03). The
    reference itself draws no segment surfaces, so it is no oracle for this scene."""
    f12 = np.load(workflows["f12_eevee"]).astype(np.float64)
    cli = _linear(app, workflows["saved_blend"], "eevee")
    assert f12.shape == cli.shape and f12.max() > 0.1
    rmse = float(np.sqrt(np.mean((np.clip(f12, 0, 1) - np.clip(cli, 0, 1)) ** 2)))
    assert rmse <= 0.03, (rmse, workflows["eevee_settings_at_f12"])


def test_cycles_on_this_build_is_said_in_the_panel_the_status_bar_and_the_log(workflows):
    assert workflows["cycles_probe"] is False
    assert "bpy.ops.petct.use_eevee()" in workflows["sidebar_buttons"]
    errors = [line for line in workflows["cycles_f12_reports"] if "renders no volume grids" in line]
    assert errors and "EEVEE" in errors[0]
    assert workflows["engine_after_button"].startswith("BLENDER_EEVEE")


def _error_banner(workflows, shot) -> int:
    """Pixels of the red error banner in the screenshot's status bar."""
    from appkit import crop, read_png
    info = workflows["screenshots"][shot]
    bar = crop(read_png(info["path"]), info["status_bar"])
    return int(((bar[..., 0] > 0.5) & (bar[..., 1] < 0.3) & (bar[..., 2] < 0.3)).sum())


@pytest.mark.parametrize("case, message", [("picture", "picture.png is a PNG image, not a DICOM, NIfTI, NRRD or TIFF volume"),
                                           ("empty", "holds no files")])
def test_import_errors_are_reported_where_the_user_looks(workflows, case, message):
    """In the Info log, and as the status bar's error banner (red), also for a failure inside
    the running import (the picture's: its first slice is read in a modal step)."""
    assert any(message in line for line in workflows["import_errors"][case]), workflows["import_errors"]
    assert _error_banner(workflows, f"{case}_error") > 30


def test_render_animation_leaves_every_render_setting_as_it_was(workflows):
    animation = workflows["animation"]
    assert animation["result"] == ["RUNNING_MODAL"] and animation["modal"]   # the UI stays live
    assert len(animation["frames"]) == 2 and animation["mp4"]
    assert animation["changed"] == {}


def test_render_reference_runs_as_a_job_is_shown_and_written_beside_the_blend(workflows):
    done = workflows["reference"]
    assert done["result"] == ["RUNNING_MODAL"] and done["modal"]      # the UI stays live
    assert done["png"] and "PET/CT Reference" in done["shown"]
    cancelled = workflows["reference_cancelled"]
    assert not cancelled["png"] and any("cancelled" in line for line in cancelled["reports"])


def test_add_segmentation_opens_at_the_study_s_folder(workflows):
    assert os.path.normpath(workflows["segmentation_browser"]) == os.path.normpath(shared("ibsi_sts001_petct_mr", "dicom"))
