"""The shading hard cases in every renderer (reference, Cycles, EEVEE, preview): finite and within
the bound of the reference, on one small synthetic study with PET partly outside the CT."""
import numpy as np
import pytest

from conftest import front_ortho_camera
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.imageio import compare

SIZE = (24, 24)
# RMSE against the reference, as measured here plus a margin (SPEC 7's 0.02 for Cycles is tested
# at 128 px on the phantom and the IBSI study). Measured: EEVEE <= 0.03 in every case; Cycles
# <= 0.021 (the opaque spikes 0.0095 and 0.0025: they were 0.032 and 0.051 while Cycles drew
# each pixel's area and the reference its centre; see scene_render.configure).
BOUND = {"cycles": 0.03, "eevee": 0.03, "preview": 0.03}


def _study_grids(extremes=False, non_finite=False):
    n = 16
    i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")
    hu = (-1000 + 2000 * i / (n - 1)).astype(np.float32)  # a ramp from air to bone along x
    hu[(i - 8) ** 2 + (j - 8) ** 2 + (k - 8) ** 2 < 16] = 300.0
    if extremes:
        hu[2:4, :, :] = -32768.0
        hu[12:14, :, :] = 32767.0
    if non_finite:
        hu[5, 5, 5], hu[6, 6, 6], hu[7, 7, 7] = np.nan, np.inf, -np.inf
    ct = Grid(hu, scaled_affine((4, 4, 4), (-30, -30, -30)), "CT", "HU", -1000.0, -975.0)
    m = 8
    a, b, c = np.meshgrid(*[np.arange(m)] * 3, indexing="ij")
    suv = (10 * np.exp(-((a - 3.5) ** 2 + (b - 3.5) ** 2 + (c - 3.5) ** 2) / 6)).astype(np.float32)
    # PET 8 mm voxels, shifted +40 mm in x: a third of it lies outside the CT.
    pet = Grid(suv, scaled_affine((8, 8, 8), (40 - 28, -28, -28)), "PT", "SUVbw", 0.0, 0.05)
    return ct, pet


CASES = {
    "left_width_0": lambda p: setattr(p.ct, "left_width", 0.0),
    "right_width_0": lambda p: setattr(p.ct, "right_width", 0.0),
    "both_widths_0": lambda p: (setattr(p.ct, "left_width", 0.0), setattr(p.ct, "right_width", 0.0)),
    "a_max_below_a_min": lambda p: (setattr(p.ct, "alpha_min", 0.08), setattr(p.ct, "alpha_max", 0.01)),
    "a_max_1": lambda p: setattr(p.ct, "alpha_max", 1.0),
    "ratio_0": lambda p: setattr(p, "fusion_ratio", 0.0),
    "ratio_1": lambda p: setattr(p, "fusion_ratio", 1.0),
    "unit_distance_0.01mm": lambda p: setattr(p, "unit_distance_mm", 0.01),
    "unit_distance_100mm": lambda p: setattr(p, "unit_distance_mm", 100.0),
    "non_finite_voxels": None,
    "int16_extremes": None,
    "pet_partly_outside_ct": lambda p: None,
}


@pytest.fixture
def hard_study(blender, empty_scene, tmp_path):
    def make(case):
        from mathutils import Matrix
        from petct_fusion.addon import study
        ct, pet = _study_grids(extremes=case == "int16_extremes", non_finite=case == "non_finite_voxels")
        obj = study.create_study_object([ct, pet], str(tmp_path / "hard.vdb"))
        p = obj.petct
        p.ct.centre, p.ct.left_width, p.ct.right_width, p.ct.alpha_min, p.ct.alpha_max = 300, 400, 300, 0.0, 0.05
        p.ct.window_lo, p.ct.window_hi = -1000, 1000
        p.pet.centre, p.pet.left_width, p.pet.right_width, p.pet.alpha_max = 10, 8, 2, 0.3
        p.fusion_ratio = 0.6
        if CASES[case]:
            CASES[case](p)
        scene = blender.context.scene
        cam = blender.data.objects.new("cam", blender.data.cameras.new("cam"))
        scene.collection.objects.link(cam)
        scene.camera = cam
        cam.data.type, cam.data.ortho_scale = "ORTHO", 0.12
        cam.data.clip_start, cam.data.clip_end = 0.01, 1.0
        cam.matrix_world = Matrix(front_ortho_camera(*SIZE, 0.12, 0.3).matrix_world)
        return scene, obj
    return make


@pytest.mark.parametrize("case", sorted(CASES))
def test_hard_case_in_every_renderer(hard_study, case):
    from petct_fusion.addon import commands
    scene, obj = hard_study(case)
    ref, _ = commands.render_image(scene, "reference", SIZE)
    assert np.isfinite(ref).all()
    if case == "both_widths_0":
        assert obj.petct.ct.to_style().spike.warnings()  # the user is warned
    for engine, samples in (("cycles", 16), ("eevee", 1), ("preview", None)):
        image, _ = commands.render_image(scene, engine, SIZE, samples)
        assert np.isfinite(image).all(), engine
        rmse = compare(image, ref)["rmse"]
        assert rmse <= BOUND[engine], f"{engine} {case}: RMSE {rmse:.4f}"


@pytest.mark.parametrize("case", ["a_max_1", "unit_distance_0.01mm"])
def test_pixel_areas_agree_where_an_opaque_spike_draws_a_sharp_edge(hard_study, case):
    """`pixels="area"`: each pixel the mean over its square (Cycles' one-pixel box, the
    reference and the preview 4x4 rays). An opaque spike draws an iso-surface whose edge is
    sharper than a pixel: there a pixel's centre and its area differ by 0.036-0.063 RMSE
    (measured), and every renderer's areas agree with the reference's."""
    from petct_fusion.addon import commands
    scene, _ = hard_study(case)
    point = commands.render_image(scene, "reference", SIZE)[0]
    area = commands.render_image(scene, "reference", SIZE, pixels="area")[0]
    assert compare(point, area)["rmse"] > 0.03           # the edge is there to be resolved
    for engine, samples in (("cycles", 16), ("preview", None)):
        image, _ = commands.render_image(scene, engine, SIZE, samples, pixels="area")
        rmse = compare(image, area)["rmse"]
        assert rmse <= BOUND[engine], f"{engine} {case} areas: RMSE {rmse:.4f}"
