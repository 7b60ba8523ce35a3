"""The LH histogram of a classification and the regions proposed on it (core/lh.py makes the
FL/FH values): each voxel's depth from the viewer, 2D counts of (FL, FH) per depth group
in bounded memory, the log image the panel shows, and the proposal of material and
boundary regions from the histogram's peaks (Sereda et al.: arcs between materials).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import Grid
from .lh import CHUNK, LHResult
from .transfer import LHRegionTF


# ---------------------------------------------------------------- depth and histograms

def depth_mm(grid: Grid, view_dir=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Distance (mm) of each voxel centre from the volume's front plane along the view
    direction (world), the paper's "distance from the viewer" made independent of where
    the viewer stands. Default: the Front view (looking along +Y, anterior first). Depth is
    affine in the index, so it is built by broadcasting: one float32 volume, no index grid."""
    d = np.asarray(view_dir, float)
    d = d / np.linalg.norm(d)
    per_index = (grid.affine[:3, :3].T @ d) * 1e3      # mm of depth per step along i, j, k
    nx, ny, nz = grid.shape
    axes = [np.arange(n, dtype=np.float64) * step for n, step in zip((nx, ny, nz), per_index)]
    lows = [float(a.min()) for a in axes]
    t = (axes[0] - lows[0]).astype(np.float32)[:, None, None] + \
        (axes[1] - lows[1]).astype(np.float32)[None, :, None]
    return t + (axes[2] - lows[2]).astype(np.float32)[None, None, :]


@dataclass
class LHHistogram:
    counts: np.ndarray               # (groups, bins, bins): [group, FL bin, FH bin]
    edges: np.ndarray                # value edges, bins + 1
    depth_edges_mm: np.ndarray       # groups + 1


QUANTILE_SAMPLES = 1 << 22


def histogram(result: LHResult, bins: int = 128, depth=None, groups: int = 1,
              value_range=None, include_inner: bool = True) -> LHHistogram:
    """LH histogram (FL on one axis, FH on the other), optionally grouped by depth (groups
    of equal voxel counts: the quantiles of depth, from at most QUANTILE_SAMPLES voxels)."""
    counts_of = result.counts if include_inner else result.boundary_counts
    if value_range:
        lo, hi = value_range
    else:
        lo, hi = result.value_range(include_inner)
    if not hi > lo:
        hi = lo + 1.0
    edges = np.linspace(lo, hi, bins + 1)
    if depth is None or groups <= 1:
        return LHHistogram(counts_of(edges)[None], edges, np.array([0.0, 1.0]))
    d = depth.reshape(-1) if include_inner else depth[result.boundary]
    d_edges = np.quantile(d[::max(1, d.size // QUANTILE_SAMPLES)], np.linspace(0, 1, groups + 1))
    d_edges[-1] = max(d_edges[-1], float(d.max())) + 1e-6   # the record's upper edge
    counts = np.zeros((groups, bins, bins), dtype=np.int64)
    for g in range(groups):
        # The first group open below, the last open above: every voxel lands in exactly one,
        # whatever precision the comparisons run in (numpy 1.x compares float32 depths with
        # the edges in float32).
        sel = np.ones(depth.shape, bool)
        if g:
            sel &= depth >= d_edges[g]
        if g < groups - 1:
            sel &= depth < d_edges[g + 1]
        counts[g] = counts_of(edges, sel)
    return LHHistogram(counts, edges, d_edges)


def log_image(hist: LHHistogram, group: int | None = None) -> np.ndarray:
    """The histogram as an image in [0, 1] (log counts), FH up, FL to the right."""
    c = hist.counts.sum(axis=0) if group is None else hist.counts[group]
    img = np.log1p(c.astype(np.float64))
    if img.max() > 0:
        img /= img.max()
    return img.T[::-1]  # rows: FH from high (top) to low; columns: FL


# ---------------------------------------------------------------- proposal

@dataclass
class Region(LHRegionTF):
    """A proposed entry of the 2D TF: the rectangle itself (transfer.LHRegionTF, what every
    renderer draws) with what the proposal knows of it."""
    kind: str = "boundary"           # "material" (on the diagonal) or "boundary"
    voxels: int = 0

    @classmethod
    def span(cls, kind: str, fl, fh, colour, opacity: float, voxels: int) -> "Region":
        return cls(float(fl[0]), float(fl[1]), float(fh[0]), float(fh[1]), tuple(colour), float(opacity),
                   kind, int(voxels))

    @property
    def fl(self) -> tuple[float, float]:
        return self.fl_lo, self.fl_hi

    @property
    def fh(self) -> tuple[float, float]:
        return self.fh_lo, self.fh_hi

    def contains(self, fl, fh):
        return (fl >= self.fl_lo) & (fl <= self.fl_hi) & (fh >= self.fh_lo) & (fh <= self.fh_hi)


def _smooth2d(a: np.ndarray, passes: int = 2) -> np.ndarray:
    out = a.astype(np.float64)
    k = np.array([0.25, 0.5, 0.25])
    for _ in range(passes):
        for axis in (0, 1):
            p = np.pad(out, [(1, 1) if ax == axis else (0, 0) for ax in range(2)], mode="constant")
            sl = lambda s: tuple(slice(s, s + out.shape[ax]) if ax == axis else slice(None) for ax in range(2))
            out = k[0] * p[sl(0)] + k[1] * p[sl(1)] + k[2] * p[sl(2)]
    return out


def _peaks(a: np.ndarray, min_fraction: float):
    """Local maxima of a 2D array above min_fraction of its maximum (3x3 neighbourhood)."""
    p = np.pad(a, 1, mode="constant", constant_values=-np.inf)
    n0, n1 = a.shape
    is_max = np.ones(a.shape, bool)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                is_max &= a >= p[1 + di:1 + di + n0, 1 + dj:1 + dj + n1]
    is_max &= a >= min_fraction * a.max()
    return np.argwhere(is_max & (a > 0))


_PALETTE = [(0.9, 0.3, 0.2), (0.2, 0.6, 0.9), (0.95, 0.8, 0.2), (0.4, 0.85, 0.4),
            (0.8, 0.4, 0.9), (0.95, 0.55, 0.2), (0.3, 0.9, 0.85), (0.9, 0.9, 0.9)]


MATERIAL_OPACITY = 0.0    # materials listed (editable) but clear: the boundaries are what LH adds
BOUNDARY_OPACITY = 0.3
MAX_MATERIALS = 4


def propose(result: LHResult, bins: int = 96, max_regions: int = 8,
            min_fraction: float = 0.02) -> list[Region]:
    """Materials as peaks on the diagonal, boundaries as off-diagonal clusters: each peak
    of the smoothed log histogram becomes a rectangle reaching halfway to the next peaks.
    At most `max_regions` in all (the renderers' slots): the MAX_MATERIALS strongest
    materials, then the strongest boundaries."""
    lo, hi = result.value_range()   # the lowest FL and the highest FH (FL <= FH)
    if not hi > lo:
        return [Region.span("material", (lo, lo), (lo, lo), _PALETTE[0], 0.1, int(result.values.size))]
    edges = np.linspace(lo, hi, bins + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    counts = result.counts(edges)
    values, inner = result.values.reshape(-1), ~result.boundary.reshape(-1)
    fl_b, fh_b = result.fl_boundary, result.fh_boundary
    smooth = _smooth2d(np.log1p(counts))
    diag_band = np.abs(np.subtract.outer(np.arange(bins), np.arange(bins))) <= 1
    regions = []
    # Materials: peaks of the diagonal.
    diag = np.array([smooth[i, i] for i in range(bins)])
    d_peaks = [i for i in range(bins) if diag[i] > 0 and diag[i] >= diag[max(i - 1, 0)]
               and diag[i] >= diag[min(i + 1, bins - 1)] and diag[i] >= min_fraction * diag.max()]
    d_peaks = _merge_close(d_peaks, diag, 3)
    d_peaks = sorted(sorted(d_peaks, key=lambda i: -diag[i])[:MAX_MATERIALS])
    for n, i in enumerate(d_peaks):
        prev = d_peaks[n - 1] if n else None
        nxt = d_peaks[n + 1] if n + 1 < len(d_peaks) else None
        a = centres[i] - (centres[i] - centres[prev]) / 2 if prev is not None else lo
        b = centres[i] + (centres[nxt] - centres[i]) / 2 if nxt is not None else hi
        # Inner voxels (FL = FH = value) in the interval, and boundary voxels with FL = FH.
        voxels = _count(lambda c: inner[c] & (values[c] >= a) & (values[c] <= b), values.size) + \
            _count(lambda c: (fl_b[c] == fh_b[c]) & (fl_b[c] >= a) & (fl_b[c] <= b), fl_b.size)
        opacity = 0.0 if n == 0 else MATERIAL_OPACITY   # the lowest (air, background) always clear
        regions.append(Region.span("material", (a, b), (a, b), _PALETTE[len(regions) % 8], opacity, voxels))
    # Boundaries: off-diagonal peaks (FH > FL).
    off = np.where(diag_band | (np.subtract.outer(np.arange(bins), np.arange(bins)) > 0), 0.0, smooth)
    peaks = _peaks(off, min_fraction)
    # A boundary lies between two materials: a peak whose FL and FH fall in the same
    # material's interval is noise or texture within that material (air's noise in a CT).
    spans = [r.fl for r in regions]

    def material_of(v):
        return next((n for n, (a, b) in enumerate(spans) if a <= v <= b), None)
    peaks = [(i, j) for i, j in peaks.tolist()
             if not spans or material_of(centres[i]) != material_of(centres[j])]
    peaks = sorted(peaks, key=lambda ij: -off[ij[0], ij[1]])[:max(max_regions - len(regions), 0)]
    for i, j in peaks:
        w = 3
        a0, a1 = edges[max(i - w, 0)], edges[min(i + w + 1, bins)]
        b0, b1 = edges[max(j - w, 0)], edges[min(j + w + 1, bins)]
        voxels = _count(lambda c: (fl_b[c] >= a0) & (fl_b[c] <= a1) & (fh_b[c] >= b0) & (fh_b[c] <= b1),
                        fl_b.size)
        regions.append(Region.span("boundary", (float(a0), float(a1)), (float(b0), float(b1)),
                              _PALETTE[len(regions) % 8], BOUNDARY_OPACITY, voxels))
    return [_pad_ends(r, lo, hi, (hi - lo) / bins) for r in regions]


def _count(selected, size: int) -> int:
    """How many voxels `selected(chunk slice)` marks, CHUNK voxels at a time (no boolean
    volumes the size of the study)."""
    return sum(int(np.count_nonzero(selected(slice(start, start + CHUNK)))) for start in range(0, size, CHUNK))


def _pad_ends(region: Region, lo: float, hi: float, pad: float) -> Region:
    """Rectangles that reach the data's lowest or highest value reach a bin beyond it: a
    GPU's filtered sample of a plateau at exactly that value can land a rounding error
    outside, and an edge there would make the renderers disagree."""
    def grow(a, b):
        return (a - pad if a <= lo else a, b + pad if b >= hi else b)
    return Region.span(region.kind, grow(*region.fl), grow(*region.fh), region.colour, region.opacity,
                  region.voxels)


def _merge_close(peaks, heights, min_gap):
    out = []
    for i in peaks:
        if out and i - out[-1] < min_gap:
            if heights[i] > heights[out[-1]]:
                out[-1] = i
            continue
        out.append(i)
    return out


def pair_accuracy(result: LHResult, truth: np.ndarray, dist: np.ndarray, tol: float = 15.0,
                  band: float = 1.5) -> float:
    """Fraction of the voxels within `band` voxels of an interface that are classified as
    boundary with (FL, FH) within `tol` of the true pair."""
    near = dist <= band
    truth_b, near_b = truth.reshape(-1, 2)[result.index], near.reshape(-1)[result.index]
    ok = (np.abs(result.fl_boundary - truth_b[:, 0]) <= tol) & (np.abs(result.fh_boundary - truth_b[:, 1]) <= tol)
    return float((ok & near_b).sum() / max(near.sum(), 1))
