"""Pre-integrated TF tables (bpy-free)."""
import numpy as np
import pytest

from petct_fusion.addon.core import preintegration as pi
from petct_fusion.addon.core.transfer import ModalityStyle, SpikeTF, lut_colour, spike_alpha


def _style(centre=100.0, width=2.0):
    return ModalityStyle(SpikeTF(centre, width, width, 0.0, 0.8), "hot", -1000.0, 1000.0)


def test_diagonal_is_the_point_transfer_function():
    style = _style(centre=0.0, width=300.0)
    tab = pi.table(style, -1000.0, 1000.0)
    knots = np.linspace(-1000, 1000, pi.TABLE_SIZE)
    assert np.allclose(tab[np.arange(256), np.arange(256), 3], spike_alpha(knots, style.spike), atol=1e-4)


def test_off_diagonal_is_the_segment_mean_and_keeps_a_thin_spike():
    style = _style(centre=103.0, width=2.0)  # 4 HU wide, far narrower than a 7.8 HU table step
    lo, hi = -1000.0, 1000.0
    tab = pi.table(style, lo, hi)
    # A segment from 0 to 300 HU crosses the spike: mean alpha = area / 300.
    mean = pi.lookup(tab, lo, hi, 0.0, 300.0)
    area = 0.8 * 2.0  # triangle: height 0.8, base 4
    assert mean[3] == pytest.approx(area / 300.0, rel=0.02)
    # Colour: the spike's own LUT colour, weighted.
    colour = mean[:3] / mean[3]
    assert np.allclose(colour, lut_colour(103.0, "hot", -1000, 1000), atol=0.01)
    # Symmetric in direction, zero for a segment that misses the spike.
    assert pi.lookup(tab, lo, hi, 300.0, 0.0)[3] == pytest.approx(mean[3], rel=1e-3)
    assert pi.lookup(tab, lo, hi, 200.0, 500.0)[3] == pytest.approx(0.0, abs=1e-6)


def test_empty_space_and_degenerate_ranges():
    style = _style(centre=-990.0, width=50.0)
    tab = pi.table(style, -1000.0, 1000.0, empty_below=-975.0)
    assert pi.lookup(tab, -1000, 1000, -990.0, -990.0)[3] == 0.0
    assert np.isfinite(tab).all()
    assert pi.value_range(np.array([5.0, 5.0])) == (5.0, 6.0)
    assert pi.value_range(np.array([np.nan, np.inf])) == (0.0, 1.0)
    assert pi.value_range(np.array([3.0, np.nan, -2.0, np.inf, -np.inf])) == (-2.0, 3.0)
    assert pi.value_range(np.zeros(0)) == (0.0, 1.0)
