"""The fused preview in the real application's live viewport.

Screenshots are decoded to linear RGB with the calibration ramp the script drew through
the preview's own composite (this viewport encodes with gamma 2.2, not the piecewise sRGB
of PNG files), then compared with the offscreen preview of the same view and projection
matrices composited over the same viewport's background (SPEC 7: linear RGB)."""
import numpy as np
import pytest

from appkit import viewport_linear

MARGIN = 24   # the region's corner widgets (overlap arrows) are not the study's pixels


@pytest.fixture(scope="module")
def viewport(app, app_study):
    result = app.script("viewport", blend=app_study, timeout=900)
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    result["linear"] = viewport_linear(result)
    return result


def _rmse(a, b):
    m = MARGIN
    return float(np.sqrt(np.mean((a[m:-m, m:-m] - b[m:-m, m:-m]) ** 2)))


@pytest.mark.parametrize("case", ["solid_persp", "first_frame", "material_persp", "solid_ortho", "camera",
                                  "lh_classified", "adaptive"])
def test_viewport_shows_what_the_offscreen_render_shows(viewport, case):
    """Measured: RMSE 0.0002-0.0005 (Solid perspective, orthographic, camera view;
    Material Preview); the bound leaves room for 8-bit screen quantisation."""
    shot, background = viewport["linear"](case), viewport["linear"](f"{case}_background")
    rgba = np.load(viewport["offscreen"][case])
    expected = np.clip(rgba[..., :3] + (1.0 - rgba[..., 3:4]) * background, 0.0, 1.0)
    assert expected.max() > 0.3, "the offscreen preview shows the study"
    assert _rmse(shot, expected) <= 0.003
    assert viewport["last_frames"][case]["quality"].startswith("full")   # "full+lh": by its LH regions


def test_blender_does_not_draw_its_own_volume(viewport):
    """With the preview on, the viewport proxy (bounds) stands in for the volume in the
    viewport and is off for renders; in Solid mode the background screenshot (everything
    but the preview) shows no smoke where the study is."""
    assert viewport["display_type"] == "BOUNDS"
    assert ["PET/CT Preview", True, False] in viewport["modifiers"]
    background = viewport["linear"]("solid_persp_background")
    assert background[MARGIN:-MARGIN, MARGIN:-MARGIN].max() < 0.01


def test_a_mesh_in_front_hides_the_study(viewport):
    front, hidden = viewport["linear"]("cube_front"), viewport["linear"]("cube_hidden")
    x, y = (int(v) for v in viewport["cube_screen"])
    rect = viewport["screenshots"]["cube_front"]["viewport"]
    x, y = x - rect[0], y - rect[1]
    cube = front[y - 3:y + 4, x - 3:x + 4]
    behind = hidden[y - 3:y + 4, x - 3:x + 4]
    # Solid shading paints the cube neutral grey; the study behind it is orange there.
    assert np.ptp(behind.mean(axis=(0, 1))) > 0.05, "the study shows colour behind the cube"
    assert np.ptp(cube.mean(axis=(0, 1))) < 0.01, "no study colour over the cube"
    assert cube.mean() > 0.05


def test_opaque_tissue_hides_a_mesh_behind(viewport):
    alone, with_plane = viewport["linear"]("opaque"), viewport["linear"]("opaque_plane_behind")
    tissue = alone.mean(axis=2) > 0.02
    from scipy import ndimage
    inner = ndimage.binary_erosion(tissue, iterations=4)
    outside = ~ndimage.binary_dilation(tissue, iterations=4)
    assert inner.sum() > 10000
    assert np.abs(with_plane - alone)[inner].max() < 0.02, "the plane shows through opaque tissue"
    assert np.abs(with_plane - alone)[outside].mean() > 0.1, "the plane is there, around the study"


def _hot_pixels(image):
    """Pixels the PET 'hot' table colours: red well above blue."""
    return int(((image[..., 0] - image[..., 2]) > 0.15).sum())


def test_controls_change_what_the_viewport_shows(viewport):
    linear = viewport["linear"]
    default = linear("control_default")
    assert _hot_pixels(default) > 2000
    assert _hot_pixels(linear("control_ct_only")) < 0.05 * _hot_pixels(default)      # fusion ratio 0
    assert _hot_pixels(linear("control_pet_spike")) < 0.05 * _hot_pixels(default)    # spike moved away
    lut = linear("control_lut")
    assert _hot_pixels(lut) < 0.05 * _hot_pixels(default) and lut.max() > 0.3        # grey, not hot
    clipped = linear("control_clip").mean(axis=2) > 0.01
    lit = default.mean(axis=2) > 0.01
    assert 0.25 * lit.sum() < clipped.sum() < 0.75 * lit.sum()                        # half cut away


def test_a_study_beyond_the_gpu_limits_is_reduced_shown_and_said(viewport):
    """The panel's texture line (memory per study; the reduction when there is one), and a
    study over the 3D texture limit drawn block-averaged in the live viewport as offscreen."""
    assert viewport["texture_summary"].startswith("GPU textures ") and "reduced" not in viewport["texture_summary"]
    assert "CT reduced " in viewport["reduced_summary"]
    assert max(viewport["reduced_ct_size"]) <= viewport["limit"] < max(viewport["full_ct_size"])
    shot, background = viewport["linear"]("reduced"), viewport["linear"]("reduced_background")
    rgba = np.load(viewport["offscreen"]["reduced"])
    expected = np.clip(rgba[..., :3] + (1.0 - rgba[..., 3:4]) * background, 0.0, 1.0)
    assert expected.max() > 0.3
    assert _rmse(shot, expected) <= 0.003


def test_a_still_view_refines_to_full_resolution_then_costs_a_composite(viewport):
    """Adaptive: once the view stops, the full frame is drawn a step per redraw at the
    region's full resolution (a move abandons it: the next redraw is interactive); once
    done, a redraw only composites the finished frame, which is the offscreen render."""
    adaptive = viewport["adaptive"]
    last = adaptive["last_frame"]
    assert last["quality"] == "full" and list(last["size"]) == adaptive["region"]
    assert last["steps"] > 1 and "refine" in adaptive["kinds"]
    assert adaptive["after_refined"]["kind"] == "composite"
    moved = viewport["adaptive_moved"]
    assert moved["before"]["kind"] == "refine"
    assert moved["after"]["kind"] == "draw" and moved["after"]["quality"].startswith("interactive")
