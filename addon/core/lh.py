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

from .grid import Grid


# ---------------------------------------------------------------- filtering

def _shift_sum(a: np.ndarray, kernel: np.ndarray, axis: int) -> np.ndarray:
    """1D correlation along one axis with edge replication, as sums of shifted arrays
    (kernels are short: radius 3-4 sigma)."""
    r = len(kernel) // 2
    pad = [(0, 0)] * a.ndim
    pad[axis] = (r, r)
    p = np.pad(a, pad, mode="edge")
    out = np.zeros(a.shape, dtype=np.float32)
    n = a.shape[axis]
    for k, w in enumerate(kernel):
        if w == 0:
            continue
        sl = [slice(None)] * a.ndim
        sl[axis] = slice(k, k + n)
        out += np.float32(w) * p[tuple(sl)]
    return out


def gaussian_kernels(sigma_vox: float):
    """Sampled Gaussian and its derivative (per voxel), radius ceil(3 sigma)."""
    if sigma_vox <= 0:
        return np.array([1.0]), np.array([-0.5, 0.0, 0.5])  # central difference
    r = max(1, int(np.ceil(3 * sigma_vox)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma_vox) ** 2)
    g /= g.sum()
    dg = -x / sigma_vox ** 2 * g
    dg /= -(dg * x).sum()  # a unit ramp differentiates to exactly 1 per voxel
    # Correlation form: out[i] = sum_k w[k] a[i + k - r]; the derivative kernel flips.
    return g, dg[::-1].copy()


def gradient_mm(values: np.ndarray, spacing_mm, sigma_mm: float = 1.0) -> np.ndarray:
    """Derivative-of-Gaussian gradient (value units per mm), shape (3, *values.shape).
    sigma_mm is isotropic in world units; per axis it becomes sigma_mm / spacing."""
    v = np.asarray(values, dtype=np.float32)
    spacing = np.asarray(spacing_mm, float)
    smooth, deriv = [], []
    for axis in range(3):
        g, dg = gaussian_kernels(sigma_mm / spacing[axis] if v.shape[axis] > 1 else 0.0)
        smooth.append(g)
        deriv.append(dg)
    grads = []
    for axis in range(3):
        out = v
        for other in range(3):
            kernel = deriv[other] if other == axis else smooth[other]
            if v.shape[other] == 1 and other == axis:
                out = np.zeros_like(v)  # no extent along this axis: no derivative
                break
            if v.shape[other] > 1 or other == axis:
                out = _shift_sum(out, kernel, other)
        grads.append(out / np.float32(spacing[axis]))
    return np.stack(grads)


def box_mean(values: np.ndarray, radius: int) -> np.ndarray:
    """Mean over the (2r+1)^3 neighbourhood (edges replicated), by cumulative sums."""
    v = np.asarray(values, dtype=np.float64)
    out = v
    for axis in range(3):
        pad = [(0, 0)] * 3
        pad[axis] = (radius + 1, radius)
        c = np.cumsum(np.pad(out, pad, mode="edge"), axis=axis)
        n = v.shape[axis]
        hi = [slice(None)] * 3
        lo = [slice(None)] * 3
        hi[axis] = slice(2 * radius + 1, 2 * radius + 1 + n)
        lo[axis] = slice(0, n)
        out = (c[tuple(hi)] - c[tuple(lo)]) / (2 * radius + 1)
    return out.astype(np.float32)


def region_deviation(values: np.ndarray, radius: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Paper equations 3 and 4: the neighbourhood mean m and the mean absolute deviation v
    of the voxel and its neighbours within `radius` voxels (a (2r+1)^3 cube)."""
    v = np.asarray(values, dtype=np.float32)
    m = box_mean(v, radius)
    p = np.pad(v, radius, mode="edge")
    dev = np.zeros(v.shape, dtype=np.float32)
    tmp = np.empty(v.shape, dtype=np.float32)   # one scratch volume: no temporaries per shift
    size = 2 * radius + 1
    nx, ny, nz = v.shape
    for i in range(size):
        for j in range(size):
            for k in range(size):
                np.subtract(p[i:i + nx, j:j + ny, k:k + nz], m, out=tmp)
                np.abs(tmp, out=tmp)
                dev += tmp
    dev /= np.float32(size ** 3)
    return m, dev


# ---------------------------------------------------------------- tracking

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


def estimate_noise_sd(values: np.ndarray) -> float:
    """Robust noise sd: median absolute deviation of first differences / 0.6745 / sqrt 2
    (edges are few, so they barely move the median). Along the first axis, or the last
    for a single row; from at most 32 slices of a volume, which suffice."""
    v = np.asarray(values)
    if v.ndim == 3:
        v = v[:, :, ::max(1, v.shape[2] // 32)]
    d = np.diff(v, axis=0 if v.shape[0] > 1 else -1).ravel()
    d = d[np.isfinite(d)]
    if not d.size:
        return 0.0
    return float(np.median(np.abs(d - np.median(d))) / 0.6745 / np.sqrt(2))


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
class Region:
    """A rectangle in (FL, FH) with a colour and an opacity: one entry of a 2D TF."""
    kind: str                        # "material" (on the diagonal) or "boundary"
    fl: tuple[float, float]
    fh: tuple[float, float]
    colour: tuple[float, float, float]
    opacity: float
    voxels: int

    def contains(self, fl, fh):
        return (fl >= self.fl[0]) & (fl <= self.fl[1]) & (fh >= self.fh[0]) & (fh <= self.fh[1])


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
        return [Region("material", (lo, lo), (lo, lo), _PALETTE[0], 0.1, int(fl.size))]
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
        regions.append(Region("material", (a, b), (a, b), _PALETTE[len(regions) % 8], opacity, int(sel.sum())))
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
        regions.append(Region("boundary", (float(a0), float(a1)), (float(b0), float(b1)),
                              _PALETTE[len(regions) % 8], BOUNDARY_OPACITY, int(sel.sum())))
    return [_pad_ends(r, lo, hi, (hi - lo) / bins) for r in regions]


def _pad_ends(region: Region, lo: float, hi: float, pad: float) -> Region:
    """Rectangles that reach the data's lowest or highest value reach a bin beyond it: a
    GPU's filtered sample of a plateau at exactly that value can land a rounding error
    outside, and an edge there would make the renderers disagree."""
    def grow(a, b):
        return (a - pad if a <= lo else a, b + pad if b >= hi else b)
    return Region(region.kind, grow(*region.fl), grow(*region.fh), region.colour, region.opacity,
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


# ---------------------------------------------------------------- a phantom with known truth

def nested_spheres(n: int = 48, blur_vox: float = 1.5, noise: float = 0.0, spacing_mm=(1.0, 1.0, 1.0),
                   shape=None, seed: int = 0):
    """Background 0, a shell of 100 (radius 0.375 n) around a core of 200 (radius 0.1875 n),
    blurred by a Gaussian of blur_vox voxels, plus Gaussian noise of sd `noise`. Returns the
    grid, the true (FL, FH) of each voxel's nearest interface, and the distance to it (voxels)."""
    shape = tuple(shape or (n, n, n))
    centre = (np.array(shape) - 1) / 2
    axes = [np.arange(m, dtype=np.float32) - c for m, c in zip(shape, centre)]
    i, j, k = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt(i ** 2 + j ** 2 + k ** 2)
    r_core, r_shell = 0.1875 * min(shape), 0.375 * min(shape)
    v = np.where(r < r_core, 200.0, np.where(r < r_shell, 100.0, 0.0)).astype(np.float32)
    g, _ = gaussian_kernels(blur_vox)
    for axis in range(3):
        v = _shift_sum(v, g, axis)
    if noise:
        v += np.random.default_rng(seed).normal(0, noise, v.shape).astype(np.float32)
    inner = np.abs(r - r_core) < np.abs(r - r_shell)
    truth = np.where(inner[..., None], np.float32([100.0, 200.0]), np.float32([0.0, 100.0]))
    dist = np.minimum(np.abs(r - r_core), np.abs(r - r_shell))
    from .grid import scaled_affine
    return Grid(v, scaled_affine(spacing_mm), "CT", "HU"), truth, dist


def pair_accuracy(result: LHResult, truth: np.ndarray, dist: np.ndarray, tol: float = 15.0,
                  band: float = 1.5) -> float:
    """Fraction of the voxels within `band` voxels of an interface that are classified as
    boundary with (FL, FH) within `tol` of the true pair."""
    near = dist <= band
    ok = (np.abs(result.fl - truth[..., 0]) <= tol) & (np.abs(result.fh - truth[..., 1]) <= tol)
    return float((ok & result.boundary & near).sum() / max(near.sum(), 1))
