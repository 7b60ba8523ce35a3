"""Segments in the real application: a study imported there with `blender -b -c
petct import --seg` (the IBSI CT's RTSTRUCT and the PET's NIfTI mask), opened in its
window: see tests/app/scripts/segments.py for the steps."""
import os
import warnings

import numpy as np
import pytest

from appkit import OUT, crop, read_png, shared


@pytest.fixture(scope="module")
def segmented_app_study(app):
    root = shared("ibsi_sts001_petct_mr")
    blend = os.path.join(OUT, "segmented", "study.blend")
    proc = app.blender_cli("import", "--ct", os.path.join(root, "dicom", "CT", "image"),
                           "--pet", os.path.join(root, "dicom", "PET", "image"),
                           "--seg", os.path.join(root, "dicom", "CT", "mask", "RS.dcm"),
                           "--seg", os.path.join(root, "nifti", "PET_mask.nii.gz"), "--out", blend)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return blend


@pytest.fixture(scope="module")
def seg(app, segmented_app_study):
    result = app.script("segments", blend=segmented_app_study, timeout=600)
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    return result


def _viewport(seg, name):
    shot = seg["screenshots"][name]
    return crop(read_png(shot["path"]), shot["viewport"])


def _green(image):
    return int(((image[..., 1] - np.maximum(image[..., 0], image[..., 2])) > 0.15).sum())


def test_the_surfaces_mesh_in_the_application(seg):
    assert [s["name"] for s in seg["segments"]] == ["GTV_Mass_CT", "PET_mask"]
    assert all(n > 1000 for n in seg["surface_vertices"].values()), seg["surface_vertices"]


def test_the_surface_shows_with_the_preview_and_hides(seg):
    shown, hidden = _viewport(seg, "with_surface"), _viewport(seg, "without_surface")
    assert _green(shown) > 2000, _green(shown)          # the GTV in green among the fused study
    hot = lambda im: int(((im[..., 0] - im[..., 2]) > 0.15).sum())   # noqa: E731 - PET uptake drawn
    assert hot(shown) > 2000 and hot(hidden) > 2000, seg["shot_tries"]
    if any(len(t) > 1 for t in seg["shot_tries"].values()):   # shown in pytest's warnings summary
        warnings.warn(f"a screenshot without the preview was taken again: {seg['shot_tries']}")
    assert _green(hidden) < 0.05 * _green(shown)
    assert np.abs(shown - hidden).mean() > 0.005


def test_the_panel_draws_the_measurements(seg):
    assert seg["panel_draws"].get("segments", 0) > 0
    assert seg["measure"] == ["FINISHED"]
    record = seg["record"]
    assert record["segment"] == "GTV_Mass_CT" and record["suv_max"] == pytest.approx(7.91, abs=0.01)
    assert record["suv_rule"].startswith("Units GML")


def test_the_probe_reads_under_the_cursor_and_stops_on_escape(seg):
    assert seg["probe_invoke"] == ["RUNNING_MODAL"] and seg["probe_modal"]
    reading, again = seg["probe"], seg["probe_again"]
    assert reading["hit"] and "hu" in reading["first_visible"] and "suv" in reading["max_suv"]
    # The cursor at the viewport's centre (the study framed there): the reading is that ray's.
    assert abs(reading["region_xy"][0] - seg["region_size"][0] // 2) <= 1
    assert reading["max_suv"] == again["max_suv"] and reading["first_visible"] == again["first_visible"]
    assert not seg["probe_after_escape"]


def test_dragging_a_clip_handle_cuts_the_study_and_its_surface(seg):
    """The +x face's arrow dragged with the mouse (xdotool) moves that face of the clip
    box in, and the GTV's surface is cut with the volume (fewer vertices)."""
    handles = seg["handles"]
    assert handles["clip_max_before"][0] == 1.0
    assert handles["clip_max_after"][0] < 0.95, handles
    assert handles["clip_max_after"][1:] == handles["clip_max_before"][1:]
    assert handles["vertices_after"] < handles["vertices_before"]


def test_dragging_the_clip_plane_handle_moves_the_plane(seg):
    plane = seg["plane"]
    assert plane["offset_after"] < plane["offset_before"] - 0.1, plane
