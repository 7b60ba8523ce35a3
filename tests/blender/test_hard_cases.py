"""The shading hard cases in every renderer (reference, Cycles, EEVEE, preview): finite and within
the bound of the reference, on one small synthetic study with PET partly outside the CT."""
import numpy as np
import pytest

from helpers import BOUND, CASES, SIZE  # noqa: F401
from petct_fusion.addon.core.imageio import compare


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
