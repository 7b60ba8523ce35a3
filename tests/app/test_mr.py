"""A third image in the real application: the IBSI CT, PET and MR T1 imported
with `blender -b -c petct import --mr` and opened in its window; see scripts/mr.py."""
import os

import numpy as np
import pytest

from appkit import OUT, offscreen_over_background, shared, viewport_linear

MARGIN = 24   # the region's corner widgets are not the study's pixels


@pytest.fixture(scope="module")
def mr(app):
    root = os.path.join(shared("ibsi_sts001_petct_mr"), "dicom")
    blend = os.path.join(OUT, "three", "study.blend")
    proc = app.blender_cli("import", "--ct", os.path.join(root, "CT", "image"),
                           "--pet", os.path.join(root, "PET", "image"),
                           "--mr", os.path.join(root, "MR_T1", "image"), "--out", blend)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = app.script("mr", blend=blend, timeout=600)
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    result["linear"] = viewport_linear(result, MARGIN)
    return result


def _expected(mr, name):
    return offscreen_over_background(mr, name, MARGIN)


@pytest.mark.parametrize("name", ["three", "no_mr"])
def test_the_viewport_shows_the_three_fused_as_the_offscreen_preview(mr, name):
    assert mr["has_mr"] and mr["mr_weight"] == pytest.approx(0.3)
    expected = mr["linear"](name), _expected(mr, name)
    assert expected[1].max() > 0.3
    assert float(np.sqrt(np.mean((expected[0] - expected[1]) ** 2))) <= 0.003
    assert mr["last_frames"][name]["quality"] == "full"


def test_the_mr_share_changes_what_the_viewport_shows(mr):
    three, no_mr = mr["linear"]("three"), mr["linear"]("no_mr")
    assert np.abs(three - no_mr).mean() > 0.005
    grey = lambda im: np.ptp(im, axis=-1) < 0.03     # noqa: E731 - MR and CT are grey, PET is hot
    lit = lambda im: im.mean(axis=-1) > 0.1          # noqa: E731
    assert (grey(three) & lit(three)).sum() > (grey(no_mr) & lit(no_mr)).sum()


def test_the_sidebar_draws_the_mr_panel_and_weight(mr):
    assert mr["panel_draws"].get("PETCT_PT_mr", 0) > 0
    assert mr["panel_draws"].get("PETCT_PT_fusion", 0) > 0
