"""What the commands write is read back as written: strict JSON (a value that is not a number is
null, never a bare NaN), CSV cells that a spreadsheet shows as text, and segment names unique so
that an added segment never replaces one."""
import json
import math

import numpy as np

from petct_fusion.addon.core import safe_write, segments
from petct_fusion.addon.core.grid import Grid, scaled_affine


def test_json_has_no_nan_or_infinity():
    text = safe_write.json_text({"suv_mean": math.nan, "ratio": [1.0, math.inf, -math.inf], "n": 3, "ok": 0.5})
    assert json.loads(text) == {"suv_mean": None, "ratio": [1.0, None, None], "n": 3, "ok": 0.5}
    assert "NaN" not in text and "Infinity" not in text


def test_a_name_that_looks_like_a_formula_is_text_in_csv():
    for name in ("=HYPERLINK(\"http://x\")", "+1", "-2+3", "@SUM(A1)", "\tx", "\rx"):
        assert safe_write.csv_cell(name) == "'" + name
    assert safe_write.csv_cell("GTV") == "GTV" and safe_write.csv_cell(-2.5) == -2.5   # numbers stay numbers


def _segment(name):
    grid = Grid(np.ones((2, 2, 2), np.float32), scaled_affine((1, 1, 1)), "seg", "fraction", 0.0, 1e-6,
                {"seg_name": name})
    return segments.Segment(name, grid, (1.0, 0.0, 0.0), "RTSTRUCT", 1)


def test_segment_names_are_made_unique_and_placed_vois_numbered():
    added = segments.unique_names({"GTV", "sphere 1"}, [_segment("GTV"), _segment("GTV"), _segment("Liver")])
    assert [s.name for s in added] == ["GTV (2)", "GTV (3)", "Liver"]
    assert added[0].mask.metadata["seg_name"] == "GTV (2)"
    assert segments.placed_name("sphere", {"sphere 1", "GTV"}) == "sphere 2"
    assert segments.placed_name("box", set()) == "box 1"


def test_a_segment_colour_is_always_one_blender_can_draw():
    assert segments.clean_colour((-5 / 255, 300 / 255, 0.0)) == (0.0, 1.0, 0.0)
    for bad in ((1.0, 0.5), (float("nan"), 0, 0), ("red", 0, 0), (1, 2, 3, 4), None, complex(1, 1)):
        assert segments.clean_colour(bad) == segments.FALLBACK_COLOUR
    seg = _segment("GTV")
    seg.colour = (2.0, -1.0, 0.5)
    assert segments.Segment(seg.name, seg.mask, (2.0, -1.0, 0.5), "RTSTRUCT").colour == (1.0, 0.0, 0.5)


def test_a_negative_roi_display_colour_becomes_a_clamped_colour():
    class Roi:
        ROIDisplayColor = [-5, 300, 0]
    assert segments._display_colour(Roi(), 0) == (0.0, 1.0, 0.0)


def test_label_maps_keep_their_labels_apart_or_refuse(tmp_path):
    import nibabel as nib
    import pytest
    from petct_fusion.addon.core.errors import InputError
    values = np.zeros((4, 4, 4), np.uint32)
    values[0, 0, 0], values[1, 1, 1] = 16777216, 16777217          # one apart, the same in float32
    path = str(tmp_path / "big.nii.gz")
    nib.save(nib.Nifti1Image(values, np.eye(4)), path)
    with pytest.raises(InputError, match="cannot be kept apart"):
        segments.load_label_map(path)
    many = np.arange(64, dtype=np.uint16).reshape(4, 4, 4) + 1
    monkey = segments.MAX_SEGMENTS
    segments.MAX_SEGMENTS = 10
    try:
        nib.save(nib.Nifti1Image(many, np.eye(4)), str(tmp_path / "many.nii.gz"))
        with pytest.raises(InputError, match="holds 64 segments; at most 10"):
            segments.load_label_map(str(tmp_path / "many.nii.gz"))
    finally:
        segments.MAX_SEGMENTS = monkey
