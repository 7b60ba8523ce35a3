"""LH classification (Sereda et al.) with the region-space criterion of the second paper.

For every voxel, FL and FH are the values found by following the gradient down and up
from the voxel until it vanishes: the two materials a boundary voxel lies between. Inner
voxels have FL = FH = their own value. Everything is vectorised over voxels with numpy
alone (the extension bundles no scipy):

- gradient: derivative of Gaussian per axis, in value units per millimetre, so that
  anisotropic voxels are respected (separable kernels, applied as shifted sums);
- inner/boundary decision: (a) gradient magnitude below a threshold (the conventional LH
  method), or (b) the region-space criterion, paper equations 3-5: the mean m and mean
  absolute deviation v of the voxel and its neighbours within a radius; boundary iff v >= r;
- FL/FH: Heun (second-order Runge-Kutta) tracking along the unit gradient in both
  directions with trilinear interpolation, for all boundary voxels at once, stopping per
  track when the gradient magnitude drops below epsilon, the value stops changing
  monotonically, the track leaves the volume, the step limit is reached, or the gradient
  magnitude passes a minimum (a plateau between two blurred boundaries, where the
  gradient never vanishes);
- depth: the distance (mm) of each voxel from the volume's front along a view direction
  (the paper groups by distance from the viewer), and LH histograms per depth group.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .filters import estimate_noise_sd, gaussian_kernels, gradient_mm, region_deviation
from .grid import Grid
from .transfer import LHRegionTF


# The inner/boundary criteria (LHSettings.method): name -> (label, what it does).
METHODS = {"region": ("Region Space", "Inner/boundary by neighbourhood deviation (paper eq. 3-5)"),
           "gradient": ("Gradient", "Inner/boundary by a gradient magnitude threshold")}


@dataclass
class TrackSettings:
    step_mm: float = 0.5             # Heun step along the unit gradient
    max_steps: int = 64
    epsilon: float | None = None     # gradient magnitude where a track stops (default: the threshold)


def packed_field(values: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """(nx, ny, nz, 4) float32: the gradient (3) and the value side by side, so one
    trilinear lookup gathers all four at each corner (16 contiguous bytes)."""
    field = np.empty(values.shape + (4,), dtype=np.float32)
    field[..., :3] = np.moveaxis(grad, 0, -1)
    field[..., 3] = values
    return field


def trilinear_packed(field: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Trilinear samples (N, 4) of a packed field at index-space points, clamped to it."""
    shape = np.array(field.shape[:3])
    q = np.clip(points, 0.0, shape - 1.0)
    i0 = np.minimum(np.floor(q).astype(np.int64), np.maximum(shape - 2, 0))
    f = (q - i0).astype(np.float32)
    flat = field.reshape(-1, 4)
    stride = np.array([shape[1] * shape[2], shape[2], 1])
    base = i0 @ stride
    step = [np.where(i0[:, a] + 1 < shape[a], stride[a], 0) for a in range(3)]  # 1-voxel axes
    out = np.zeros((len(q), 4), dtype=np.float32)
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = wx * (f[:, 1] if dy else 1.0 - f[:, 1])
            for dz in (0, 1):
                w = wy * (f[:, 2] if dz else 1.0 - f[:, 2])
                out += w[:, None] * flat[base + dx * step[0] + dy * step[1] + dz * step[2]]
    return out


def track(values: np.ndarray, grad: np.ndarray, spacing_mm, seeds: np.ndarray, direction: float,
          epsilon: float, settings: TrackSettings, progress=None, field=None) -> np.ndarray:
    """Value where tracks from `seeds` (N, 3 index points) along +/- the gradient stop.
    Heun's method on dx/ds = g/|g| in mm, converted to index units per axis. `field` is
    packed_field(values, grad) when the caller has it already. `progress(fraction)` is
    called after each step (raising from it cancels)."""
    field = packed_field(values, grad) if field is None else field
    spacing = np.asarray(spacing_mm, float)
    shape = np.array(values.shape, float)
    pos = seeds.astype(np.float64).copy()
    here = trilinear_packed(field, pos)       # (g, value) at each track's current point
    value = here[:, 3].astype(np.float64)
    alive = np.ones(len(pos), dtype=bool)
    last_mag = np.full(len(pos), -np.inf)     # no previous step yet
    falling = np.zeros(len(pos), dtype=bool)  # |g| has started to fall along the track
    h = settings.step_mm

    def velocity(sample):
        g = sample[:, :3].astype(np.float64)
        mag = np.linalg.norm(g, axis=1)
        unit = np.where(mag[:, None] > 0, g / np.maximum(mag, 1e-30)[:, None], 0.0)
        return direction * unit / spacing, mag   # index units per mm of path

    for step in range(settings.max_steps):
        idx = np.nonzero(alive)[0]
        if not len(idx):
            break
        if progress is not None:
            progress(step / settings.max_steps)
        p = pos[idx]
        k1, mag = velocity(here[idx])
        stop = mag < epsilon
        k2, _ = velocity(trilinear_packed(field, p + h * k1))
        p_new = p + 0.5 * h * (k1 + k2)
        outside = np.any((p_new < 0) | (p_new > shape - 1), axis=1)
        there = trilinear_packed(field, p_new)  # the next step's start, if the track goes on
        v_new = there[:, 3].astype(np.float64)
        # Monotonic: up the gradient the value must rise, down it must fall.
        not_monotonic = direction * (v_new - value[idx]) <= 0
        # Past the plateau: |g| fell and now rises again (the next boundary's slope).
        past_minimum = falling[idx] & (mag > last_mag[idx])
        falling[idx] |= mag < last_mag[idx]
        last_mag[idx] = mag
        ends = stop | outside | not_monotonic | past_minimum
        move = ~ends
        pos[idx[move]] = p_new[move]
        value[idx[move]] = v_new[move]
        here[idx[move]] = there[move]
        alive[idx[ends]] = False
    return value


# ---------------------------------------------------------------- classification

@dataclass
class LHSettings:
    method: str = "region"           # "region" (paper eq. 3-5) or "gradient" (conventional)
    sigma_mm: float = 1.0            # derivative-of-Gaussian scale
    gradient_threshold: float | None = None  # value/mm; default: from the data (see below)
    radius: int = 1                  # region-space neighbourhood radius, voxels
    r: float | None = None           # region-space deviation threshold; default from the data
    track: TrackSettings = field(default_factory=TrackSettings)


@dataclass
class LHResult:
    fl: np.ndarray                   # float32, volume shape
    fh: np.ndarray
    boundary: np.ndarray             # bool
    gradient_magnitude: np.ndarray   # value / mm
    settings: LHSettings
    thresholds: dict

    def pairs(self, mask=None) -> np.ndarray:
        m = self.boundary if mask is None else mask
        return np.stack([self.fl[m], self.fh[m]], axis=1)


def noise_gradient_sd(noise: float, spacing_mm, sigma_mm: float) -> float:
    """Standard deviation of one gradient component (value/mm) that white noise of sd
    `noise` gives through the derivative-of-Gaussian filter (the largest over the axes)."""
    spacing = np.asarray(spacing_mm, float)
    sds = []
    for axis in range(3):
        sd = noise
        for other in range(3):
            g, dg = gaussian_kernels(sigma_mm / spacing[other])
            sd *= np.linalg.norm(dg if other == axis else g)
        sds.append(sd / spacing[axis])
    return float(max(sds))


def region_noise_threshold(noise: float, radius: int) -> float:
    """r just above the mean absolute deviation that noise alone gives in the neighbourhood:
    its mean (sqrt(2/pi) sd, times sqrt((n-1)/n)) plus four of its standard deviations
    (sqrt(1 - 2/pi) sd / sqrt(n), for n samples)."""
    n = (2 * radius + 1) ** 3
    mean = np.sqrt(2 / np.pi) * np.sqrt((n - 1) / n) * noise
    return float(mean + 4 * np.sqrt(1 - 2 / np.pi) / np.sqrt(n) * noise)


def classify(grid: Grid, settings: LHSettings | None = None, progress=None) -> LHResult:
    """FL and FH for every voxel of the grid. `progress(fraction)` is called between
    stages; raising from it cancels (the operator's Esc)."""
    s = settings or LHSettings()
    if s.method not in METHODS:
        raise ValueError(f"unknown LH method {s.method!r}; choose region or gradient")
    report = progress or (lambda f: None)
    values = grid.sanitized().astype(np.float32)
    spacing = grid.spacing_mm
    grad = gradient_mm(values, spacing, s.sigma_mm)
    report(0.3)
    mag = np.sqrt((grad ** 2).sum(axis=0))
    value_range = float(values.max() - values.min()) if values.size else 0.0
    # Default thresholds: just above what noise alone gives, and a small fraction of the
    # value range so that a noise-free volume still has inner voxels.
    noise = estimate_noise_sd(values)
    g_thr = s.gradient_threshold
    if g_thr is None:
        g_thr = max(4.0 * noise_gradient_sd(noise, spacing, s.sigma_mm),
                    0.002 * value_range / max(s.sigma_mm, 1e-6))
    thresholds = {"gradient": float(g_thr), "noise": noise}
    # Float round-off on a plateau is not a boundary: thresholds never go below this.
    floor = 1e-5 * max(float(np.abs(values).max()) if values.size else 0.0, 1.0)
    if s.method == "gradient":
        boundary = mag > max(g_thr, floor)
    else:
        _, dev = region_deviation(values, s.radius)
        r = s.r if s.r is not None else max(region_noise_threshold(noise, s.radius), 0.01 * value_range)
        thresholds["r"] = float(r)
        boundary = dev > max(r, floor)
    boundary &= mag > floor  # a plateau has no direction to track along
    report(0.5)
    fl = values.copy()
    fh = values.copy()
    seeds = np.argwhere(boundary).astype(np.float64)
    eps = s.track.epsilon if s.track.epsilon is not None else g_thr
    if len(seeds):
        field = packed_field(values, grad)
        low = track(values, grad, spacing, seeds, -1.0, eps, s.track, lambda f: report(0.5 + 0.25 * f), field)
        report(0.75)
        high = track(values, grad, spacing, seeds, +1.0, eps, s.track, lambda f: report(0.75 + 0.25 * f), field)
        b = tuple(seeds.astype(np.int64).T)
        fl[b], fh[b] = np.minimum(low, high), np.maximum(low, high)
    report(1.0)
    return LHResult(fl, fh, boundary, mag.astype(np.float32), s, thresholds)


# ---------------------------------------------------------------- depth and histograms

def depth_mm(grid: Grid, view_dir=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Distance (mm) of each voxel centre from the volume's front plane along the view
    direction (world), the paper's "distance from the viewer" made independent of where
    the viewer stands. Default: the Front view (looking along +Y, anterior first)."""
    d = np.asarray(view_dir, float)
    d = d / np.linalg.norm(d)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), axis=-1)
    world_mm = (ijk.reshape(-1, 3) @ grid.affine[:3, :3].T + grid.affine[:3, 3]) * 1e3
    t = world_mm @ d
    return (t - t.min()).reshape(grid.shape).astype(np.float32)


@dataclass
class LHHistogram:
    counts: np.ndarray               # (groups, bins, bins): [group, FL bin, FH bin]
    edges: np.ndarray                # value edges, bins + 1
    depth_edges_mm: np.ndarray       # groups + 1


def histogram(result: LHResult, bins: int = 128, depth=None, groups: int = 1,
              value_range=None, include_inner: bool = True) -> LHHistogram:
    """LH histogram (FL on one axis, FH on the other), optionally grouped by depth."""
    mask = np.ones(result.fl.shape, bool) if include_inner else result.boundary.copy()
    fl, fh = result.fl[mask], result.fh[mask]
    lo, hi = value_range or (float(min(fl.min(), fh.min())), float(max(fl.max(), fh.max())))
    if not hi > lo:
        hi = lo + 1.0
    edges = np.linspace(lo, hi, bins + 1)
    if depth is None or groups <= 1:
        d = np.zeros(fl.shape)
        d_edges = np.array([0.0, 1.0])
        groups = 1
    else:
        d = depth[mask]
        d_edges = np.quantile(d, np.linspace(0, 1, groups + 1))
        d_edges[-1] += 1e-6
    counts = np.zeros((groups, bins, bins), dtype=np.int64)
    g_index = np.clip(np.searchsorted(d_edges, d, side="right") - 1, 0, groups - 1)
    for g in range(groups):
        sel = g_index == g
        counts[g], _, _ = np.histogram2d(fl[sel], fh[sel], bins=[edges, edges])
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
    fl, fh = result.fl.ravel(), result.fh.ravel()
    lo, hi = float(fl.min()), float(fh.max())
    if not hi > lo:
        return [Region.span("material", (lo, lo), (lo, lo), _PALETTE[0], 0.1, int(fl.size))]
    edges = np.linspace(lo, hi, bins + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    counts, _, _ = np.histogram2d(fl, fh, bins=[edges, edges])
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
        sel = (fl == fh) & (fl >= a) & (fl <= b)
        opacity = 0.0 if n == 0 else MATERIAL_OPACITY   # the lowest (air, background) always clear
        regions.append(Region.span("material", (a, b), (a, b), _PALETTE[len(regions) % 8], opacity, int(sel.sum())))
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
        sel = result.boundary.ravel() & (fl >= a0) & (fl <= a1) & (fh >= b0) & (fh <= b1)
        regions.append(Region.span("boundary", (float(a0), float(a1)), (float(b0), float(b1)),
                              _PALETTE[len(regions) % 8], BOUNDARY_OPACITY, int(sel.sum())))
    return [_pad_ends(r, lo, hi, (hi - lo) / bins) for r in regions]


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
    ok = (np.abs(result.fl - truth[..., 0]) <= tol) & (np.abs(result.fh - truth[..., 1]) <= tol)
    return float((ok & result.boundary & near).sum() / max(near.sum(), 1))
