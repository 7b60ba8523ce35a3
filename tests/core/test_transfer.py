"""SPEC 2-5 transfer math, including the hard cases."""
import numpy as np
import pytest

from petct_fusion.addon.core.transfer import (ALPHA_CLAMP, SpikeTF, extinction_per_m, fuse_shares, fusion_shares,
                                              lut_colour, spike_alpha)


def fuse(alpha_ct, rgb_ct, alpha_pet, rgb_pet, ratio):
    return fuse_shares({"ct": (alpha_ct, rgb_ct), "pet": (alpha_pet, rgb_pet)}, fusion_shares(ratio))


def test_spike_shape():
    tf = SpikeTF(centre=100, left_width=50, right_width=100, alpha_min=0.1, alpha_max=0.9)
    x = np.array([0, 50, 75, 100, 150, 200, 300])
    expect = 0.1 + 0.8 * np.array([0, 0, 0.5, 1, 0.5, 0, 0])
    np.testing.assert_allclose(spike_alpha(x, tf), expect)


def test_zero_left_width_is_a_step():
    tf = SpikeTF(100, 0, 10, 0, 1)
    np.testing.assert_allclose(spike_alpha([99.999, 100, 105, 110], tf), [0, 1, 0.5, 0])


def test_zero_right_width_is_a_step():
    tf = SpikeTF(100, 10, 0, 0, 1)
    np.testing.assert_allclose(spike_alpha([90, 95, 100, 100.001], tf), [0, 0.5, 1, 0])


def test_both_widths_zero_selects_one_value_and_warns():
    tf = SpikeTF(5, 0, 0, 0, 1)
    np.testing.assert_allclose(spike_alpha([4.9, 5, 5.1], tf), [0, 1, 0])
    assert any("single value" in w for w in tf.warnings())


def test_inverted_spike_hides_the_selected_range():
    tf = SpikeTF(0, 10, 10, alpha_min=0.8, alpha_max=0.2)
    np.testing.assert_allclose(spike_alpha([-20, 0, 20], tf), [0.8, 0.2, 0.8])


def test_non_finite_values_are_transparent():
    tf = SpikeTF(0, 10, 10, alpha_min=0.5, alpha_max=1)
    out = spike_alpha([np.nan, np.inf, -np.inf, 0], tf)
    np.testing.assert_allclose(out, [0, 0, 0, 1])


def test_opaque_alpha_gives_large_finite_extinction():
    sigma = extinction_per_m([1.0, 1 - 1e-9, 0.0], unit_distance_mm=1.0)
    assert np.all(np.isfinite(sigma))
    assert sigma[0] == pytest.approx(-np.log(1 - ALPHA_CLAMP) / 1e-3)
    assert sigma[2] == 0


@pytest.mark.parametrize("d0_mm", [0.01, 1.0, 100.0])
def test_extinction_reproduces_alpha_over_unit_distance(d0_mm):
    alpha = np.array([0.01, 0.3, 0.9])
    sigma = extinction_per_m(alpha, d0_mm)
    np.testing.assert_allclose(1 - np.exp(-sigma * d0_mm * 1e-3), alpha, rtol=1e-9)


def test_lut_clamps_and_interpolates():
    rgb = lut_colour([-10, 0, 50, 100, 1e9], "grayscale", 0, 100)
    np.testing.assert_allclose(rgb[:, 0], [0, 0, 0.5, 1, 1])
    hot = lut_colour([0.375, 0.75], "hot", 0, 1)
    np.testing.assert_allclose(hot, [[1, 0, 0], [1, 1, 0]])


def test_fusion_ratio_extremes_and_bounds():
    a_ct, a_pet = np.array([0.4, 0.0, 1.0]), np.array([0.6, 0.0, 1.0])
    c_ct, c_pet = np.tile([0.5, 0.5, 0.5], (3, 1)), np.tile([1.0, 0, 0], (3, 1))
    for r, expect_alpha, expect_rgb in ((0, a_ct, c_ct), (1, a_pet, c_pet)):
        alpha, rgb = fuse(a_ct, c_ct, a_pet, c_pet, r)
        np.testing.assert_allclose(alpha, expect_alpha)
        np.testing.assert_allclose(rgb[expect_alpha > 0], expect_rgb[expect_alpha > 0])
    alpha, rgb = fuse(a_ct, c_ct, a_pet, c_pet, 0.7)
    assert np.all(alpha <= 1) and np.all(np.isfinite(rgb))
    np.testing.assert_allclose(rgb[1], 0)  # no opacity: no colour, no NaN
    np.testing.assert_allclose(alpha[0], 0.7 * 0.6 + 0.3 * 0.4)
