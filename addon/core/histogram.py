"""The value histogram of one modality with its spike drawn over it (the panel's TF view).

Counts are computed once per grid (value_histogram); the image (histogram_image) is
redrawn on every TF change from those counts, so moving the spike costs no pass over the
volume. Empty space (values below empty_below) is left out: it would dwarf everything.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .transfer import SpikeTF, spike_alpha

BAR = (0.55, 0.55, 0.6, 1.0)
SPIKE = (1.0, 0.8, 0.1, 1.0)
WINDOW = (0.3, 0.6, 1.0, 1.0)
BACKGROUND = (0.08, 0.08, 0.08, 1.0)


@dataclass
class ValueHistogram:
    counts: np.ndarray       # per bin
    lo: float                # value at the left edge of bin 0
    hi: float                # value at the right edge of the last bin


def value_histogram(values: np.ndarray, empty_below: float = -np.inf, bins: int = 256) -> ValueHistogram:
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v) & (v >= empty_below)]
    if not v.size:
        return ValueHistogram(np.zeros(bins, np.int64), 0.0, 1.0)
    lo, hi = float(np.percentile(v, 0.1)), float(np.percentile(v, 99.9))
    if not hi > lo:
        lo, hi = lo - 0.5, lo + 0.5
    counts, _ = np.histogram(v, bins=bins, range=(lo, hi))
    return ValueHistogram(counts, lo, hi)


def histogram_image(h: ValueHistogram, spike: SpikeTF, window=None, height: int = 96) -> np.ndarray:
    """RGBA float image (height, bins), row 0 at the bottom (Blender's pixel order): log
    counts as grey bars, the spike's opacity as a yellow curve (full height = opacity 1),
    the LUT window's ends as blue lines."""
    bins = len(h.counts)
    img = np.empty((height, bins, 4), np.float32)
    img[:] = BACKGROUND
    logc = np.log1p(h.counts.astype(np.float64))
    bar = np.zeros(bins, int) if logc.max() <= 0 else np.round(logc / logc.max() * (height - 1)).astype(int)
    rows = np.arange(height)[:, None]
    img[rows < bar[None, :]] = BAR
    centres = h.lo + (np.arange(bins) + 0.5) * (h.hi - h.lo) / bins
    if window is not None:
        for value in window:
            col = int(np.floor((value - h.lo) / (h.hi - h.lo) * bins))
            if 0 <= col < bins:
                img[:, col] = WINDOW
    curve = np.clip(np.round(spike_alpha(centres, spike) * (height - 1)).astype(int), 0, height - 1)
    # Join neighbouring columns so that steep flanks stay visible as lines.
    for col in range(bins):
        a = curve[col]
        b = curve[col + 1] if col + 1 < bins else a
        img[min(a, b):max(a, b) + 1, col] = SPIKE
    return img
