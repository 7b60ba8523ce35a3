"""Pre-integrated transfer functions for the preview (an option, for thin spikes).

Between two planes a ray's value is taken to change linearly from the front sample
x_f to the back sample x_b. The table holds, for every (x_f, x_b) on a grid over the
modality's value range, the segment's mean opacity and mean opacity-weighted colour:

    mean_alpha(x_f, x_b) = (1 / (x_b - x_f)) * integral from x_f to x_b of alpha(x) dx
    mean_colour          = (1 / (x_b - x_f)) * integral of alpha(x) L(x) dx

from running integrals of alpha and alpha*L on a fine value grid, so a spike narrower
than the value step between planes still shows with its full area. Fusion (SPEC 5) and
the opacity of the step (SPEC 4) are then applied to these means per fragment.
"""
from __future__ import annotations

import numpy as np

from .transfer import ModalityStyle, lut_colour, spike_alpha

FINE_SAMPLES = 8192   # value grid for the running integrals
TABLE_SIZE = 256      # table entries per axis (bilinear between them on the GPU)


def value_range(values: np.ndarray) -> tuple[float, float]:
    """(lo, hi) of the finite values, hi > lo. Plain min and max first: only a volume with
    NaN or inf pays for the finite ones' copy (3.0 s for a 512x512x300 CT here, against
    0.1 s)."""
    lo, hi = (float(values.min()), float(values.max())) if values.size else (np.nan, np.nan)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        finite = values[np.isfinite(values)]
        if not finite.size:
            return 0.0, 1.0
        lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def table(style: ModalityStyle, lo: float, hi: float, empty_below: float = -np.inf,
          size: int = TABLE_SIZE) -> np.ndarray:
    """(size, size, 4) float32: [front index, back index] -> (mean alpha * colour, mean alpha).
    Entry (i, j) is for x_f = lo + i * step, x_b = lo + j * step, step = (hi - lo) / (size - 1)."""
    x = np.linspace(lo, hi, FINE_SAMPLES)
    alpha = np.where(x >= empty_below, spike_alpha(x, style.spike), 0.0)
    weighted = alpha[:, None] * lut_colour(x, style.lut, style.window_lo, style.window_hi)
    dx = x[1] - x[0]
    # Running integrals (trapezoid), one column per quantity: alpha*R, alpha*G, alpha*B, alpha.
    f = np.concatenate([weighted, alpha[:, None]], axis=1)
    running = np.concatenate([np.zeros((1, 4)), np.cumsum((f[1:] + f[:-1]) * 0.5 * dx, axis=0)])
    knots = np.linspace(lo, hi, size)
    at_knots = np.stack([np.interp(knots, x, running[:, c]) for c in range(4)], axis=1)
    point = np.stack([np.interp(knots, x, f[:, c]) for c in range(4)], axis=1)
    diff = at_knots[None, :, :] - at_knots[:, None, :]           # [front, back]
    span = (knots[None, :] - knots[:, None])[..., None]
    out = np.where(np.abs(span) > 0, diff / np.where(span == 0, 1.0, span), point[:, None, :])
    # The diagonal is the point value itself (a segment of no value change).
    idx = np.arange(size)
    out[idx, idx] = point
    return out.astype(np.float32)


def lookup(tab: np.ndarray, lo: float, hi: float, x_front, x_back) -> np.ndarray:
    """Bilinear lookup as the GPU does it (for tests): (..., 4)."""
    size = tab.shape[0]
    u = np.clip((np.asarray(x_front, float) - lo) / (hi - lo) * (size - 1), 0, size - 1)
    v = np.clip((np.asarray(x_back, float) - lo) / (hi - lo) * (size - 1), 0, size - 1)
    i0 = np.minimum(np.floor(u).astype(int), size - 2)
    j0 = np.minimum(np.floor(v).astype(int), size - 2)
    fu, fv = (u - i0)[..., None], (v - j0)[..., None]
    return ((1 - fu) * (1 - fv) * tab[i0, j0] + fu * (1 - fv) * tab[i0 + 1, j0]
            + (1 - fu) * fv * tab[i0, j0 + 1] + fu * fv * tab[i0 + 1, j0 + 1])
