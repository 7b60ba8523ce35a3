"""No label of the sidebar's panels or of the import browser is cut at the default window
(1600x1000) and sidebar width: see tests/app/scripts/layout.py and tests/app/layout_model.py."""
import os

import pytest

from appkit import OUT, shared


@pytest.fixture(scope="module")
def layout(app):
    study = shared("ibsi_sts001_petct_mr", "dicom")
    blend = os.path.join(OUT, "layout_study", "ibsi.blend")
    proc = app.blender_cli("import", "--folder", study, "--out", blend)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = app.script("layout", blend=blend, args=[study], timeout=600, env={"PETCT_APP_WATCHDOG_S": "300"})
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    return result


def test_every_sub_panel_of_a_full_study_draws(layout):
    drawn = set(layout["sidebar"]["drawn"])
    for key in ("ct", "pet", "mr"):
        assert {f"PETCT_PT_{key}", f"PETCT_PT_{key}_advanced"} <= drawn
    assert {"PETCT_PT_study", "PETCT_PT_render", "PETCT_PT_fusion", "PETCT_PT_preview", "PETCT_PT_segments",
            "PETCT_PT_classification"} <= drawn


def test_no_label_in_the_sidebar_is_cut(layout):
    assert layout["sidebar"]["cut"] == {}, layout["sidebar"]


def test_no_label_in_the_import_browser_is_cut(layout):
    assert layout["browser"]["cut"] == [], layout["browser"]
