"""The whole UI in the application, driven with real mouse and keyboard events: see
tests/app/scripts/ui.py for what each step does."""
import numpy as np
import pytest

from appkit import crop, read_png, shared


@pytest.fixture(scope="module")
def ui(app, app_study, phantom_dicom, large_ct_dicom):
    drop = shared("totalsegmentator_ct", "example_ct_sm.nii.gz")
    result = app.script("ui", blend=app_study, args=[phantom_dicom[0], drop, large_ct_dicom], timeout=1200)
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    return result


def _shot(ui, name, rect=None):
    image = read_png(ui["screenshots"][name]["path"])
    return crop(image, rect or ui["screenshots"][name]["viewport"])


def _hot(image):
    return int(((image[..., 0] - image[..., 2]) > 0.15).sum())


def _heat(image):
    """How much hot colour (red over blue) the image holds, summed: follows the PET weight."""
    return float(np.clip(image[..., 0] - image[..., 2], 0, None).sum())


def test_the_sidebar_tab_and_every_sub_panel_draw(ui):
    assert ui["tab"] == "PET/CT"
    rect = ui["sidebar"]
    assert np.abs(_shot(ui, "sidebar_item_tab", rect) - _shot(ui, "sidebar_petct_tab", rect)).mean() > 0.02
    for panel in ("PETCT_PT_study", "PETCT_PT_ct", "PETCT_PT_pet", "PETCT_PT_fusion", "PETCT_PT_preview",
                  "PETCT_PT_classification"):
        assert ui["panel_draws"].get(panel, 0) > 0, panel
    for button in ("petct.fusion_ratio", "petct.ct.centre", "petct.pet.lut", "petct.clip_min[0]",
                   "bpy.ops.petct.import_study()", "bpy.ops.petct.ct_preset_add()", "bpy.ops.petct.denoise()"):
        assert button in ui["buttons"], button


def test_typed_values_and_a_menu_pick_change_the_viewport(ui):
    tries = ui["tries"]
    assert all(tries[k] != "failed" for k in ("fusion", "centre", "lut")), tries
    before, fusion = _shot(ui, "before_edits"), _shot(ui, "after_fusion_edit")
    centre, lut = _shot(ui, "after_centre_edit"), _shot(ui, "after_lut_pick")
    # PET weight 0.7 -> 0.2 (measured 0.61); the hot spheres still show (an empty frame,
    # the axis line's red alone, measured 0.15)
    assert 0.4 * _heat(before) < _heat(fusion) < 0.75 * _heat(before)
    assert _heat(centre) > 0.4 * _heat(before)                 # the study drawn after this edit too
    assert (np.abs(centre - fusion).max(axis=2) > 0.03).sum() > 2000   # the CT spike moved (measured 6286)
    assert _heat(lut) < 0.3 * _heat(centre)                    # PET in grey, not hot (measured 0.18)


def test_undo_takes_back_the_last_edit_only(ui):
    assert ui["after_undo"] == {"lut": "hot", "centre": 700.0, "fusion": 0.2}


def test_a_cut_typed_in_the_panel_brings_the_clip_group_into_the_material(ui):
    assert ui["tries"]["clip"] != "failed"
    assert ui["clip_before"] == {"clip_min_x": 0.0, "clip_group": False, "intact": True}
    assert ui["clip_after"] == {"clip_min_x": 0.5, "clip_group": True, "intact": True}


def test_presets_apply_add_and_remove_through_the_menu(ui):
    assert ui["tries"]["preset_applied"] != "failed"           # CT Bone from the menu
    assert ui["preset_added"] and ui["preset_menu_label"] == "Ui Test"
    assert ui["preset_removed"]


def test_the_histogram_is_drawn_in_the_panel(ui):
    assert ui["histogram_image"]
    rect = ui["sidebar"]
    assert np.abs(_shot(ui, "sidebar_histogram", rect) - _shot(ui, "sidebar_petct_tab", rect)).max() > 0.3


def test_import_through_the_file_browser_and_esc_cancels(ui):
    assert ui["file_browser_opened"] == [True, True]
    assert ui["imported"]["new_objects"] == 1
    cancelled = ui["cancelled_import"]
    assert cancelled == {"new_objects": 0, "new_temp_files": [], "new_files_beside_blend": []}


@pytest.mark.parametrize("job", ["Classify (LH)", "Denoise"])
def test_jobs_show_progress_and_esc_leaves_the_study_as_it_was(ui, job):
    short = {"Classify (LH)": "classify_lh", "Denoise": "denoise"}[job]
    assert f"PETCT_OT_{short}" in ui["jobs_running"][job]
    assert ui["tries"][f"{short}_escape"] != "failed"
    assert ui["cancelled_jobs"][job]["vdb_unchanged"] and ui["cancelled_jobs"][job]["regions"] == 0


def test_a_finished_classification_shows_its_regions_and_image(ui):
    done = ui["classified"]
    assert done["regions"] > 0 and done["lh_enabled"] and done["image"]
    assert done["tracked_on"] == "gpu"   # the job's GPU work came back to the main thread and ran
    rect = ui["sidebar"]
    assert np.abs(_shot(ui, "sidebar_classified", rect) - _shot(ui, "sidebar_scrolled", rect)).max() > 0.3
    # The viewport draws the classified study (its boundary regions), not an empty view.
    x, y, _w, h = ui["screenshots"]["sidebar_classified"]["viewport"]
    left = [x, y, rect[0] - x - 8, h]   # the viewport left of the sidebar
    shown = np.abs(_shot(ui, "sidebar_classified", left) - _shot(ui, "classified_hidden", left)).max(axis=2)
    assert (shown > 0.05).sum() > 5000


def test_a_file_dropped_on_the_viewport_imports(ui):
    assert ui["drop_poll"] and ui["dropped"] == 1
