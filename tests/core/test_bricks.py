"""Brick value ranges (core/bricks.py), what the preview's empty-space skipping trusts: each
brick's range must hold every voxel of the brick and of its 26 neighbours, exactly as a
brute-force scan finds them, for sizes that are not multiples of the brick."""
import itertools

import numpy as np
import pytest

from petct_fusion.addon.core import bricks


def _brute_force(values, brick):
    nb = [-(-n // brick) for n in values.shape]
    out = np.empty((*nb, 2), np.float32)
    for b in itertools.product(*(range(n) for n in nb)):
        box = tuple(slice(max(0, (c - 1) * brick), min(n, (c + 2) * brick)) for c, n in zip(b, values.shape))
        out[b] = values[box].min(), values[box].max()
    return out


@pytest.mark.parametrize("shape, brick", [((1, 1, 1), 8), ((7, 9, 8), 8), ((16, 17, 3), 8),
                                          ((33, 8, 65), 8), ((10, 11, 12), 4)])
def test_brick_ranges_hold_every_neighbouring_voxel(shape, brick):
    values = np.random.default_rng(sum(shape)).normal(size=shape).astype(np.float32)
    assert np.array_equal(bricks.brick_ranges(values, brick), _brute_force(values, brick))
