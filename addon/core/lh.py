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

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .filters import (Workspace, estimate_noise_sd, gaussian_kernels, gradient_component_mm, region_deviation,
                      spans)
from .grid import Grid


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
    shape = np.array(field.shape[:3], float)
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
    """FL and FH of every voxel. Inner voxels keep their own value (FL = FH = value), so
    only the boundary voxels' pairs are stored: a 512x512x1200 CT's FL and FH would be two
    more volumes of 1.2 GB each, its boundary voxels' pairs (2-50% of the voxels) are a
    fraction of that. `fl` and `fh` give the dense volumes, made on each use."""
    values: np.ndarray               # float32, volume shape: the input (not a copy; read only)
    boundary: np.ndarray             # bool, volume shape
    index: np.ndarray                # flat (C order) indices of the boundary voxels, any order
    fl_boundary: np.ndarray          # float32, FL of the voxel at each index
    fh_boundary: np.ndarray
    settings: LHSettings
    thresholds: dict
    tracked_on: str = "cpu"          # where the tracks ran: "cpu" (numpy) or "gpu"

    @classmethod
    def from_dense(cls, fl, fh, boundary, settings, thresholds, tracked_on: str = "cpu") -> "LHResult":
        """From FL and FH volumes whose inner voxels hold FL = FH (as classify makes them)."""
        index = np.flatnonzero(boundary)
        fl = np.asarray(fl, np.float32)
        return cls(fl, np.asarray(boundary, bool), index, fl.reshape(-1)[index],
                   np.asarray(fh, np.float32).reshape(-1)[index], settings, thresholds, tracked_on)

    @property
    def fl(self) -> np.ndarray:
        return self._dense(self.fl_boundary)

    @property
    def fh(self) -> np.ndarray:
        return self._dense(self.fh_boundary)

    def _dense(self, at_boundary: np.ndarray) -> np.ndarray:
        out = np.array(self.values, np.float32)        # a copy: the inner voxels' FL = FH
        out.reshape(-1)[self.index] = at_boundary
        return out

    def inner_range(self) -> tuple[float, float] | None:
        """(min, max) of the inner voxels' values, CHUNK voxels at a time; None if none."""
        lo, hi = np.inf, -np.inf
        v, b = self.values.reshape(-1), self.boundary.reshape(-1)
        for start in range(0, v.size, CHUNK):
            inner = v[start:start + CHUNK][~b[start:start + CHUNK]]
            if inner.size:
                lo, hi = min(lo, inner.min()), max(hi, inner.max())
        return (lo, hi) if hi >= lo else None

    def value_range(self, include_inner: bool = True) -> tuple[float, float]:
        """(lowest, highest) of FL and FH over every voxel, or the boundary voxels only."""
        ends = [(min(self.fl_boundary.min(), self.fh_boundary.min()),
                 max(self.fl_boundary.max(), self.fh_boundary.max()))] if self.index.size else []
        inner = self.inner_range() if include_inner else None
        ends += [inner] if inner is not None else []
        if not ends:
            raise ValueError("no voxels to take a range of")
        return float(min(e[0] for e in ends)), float(max(e[1] for e in ends))

    def counts(self, edges: np.ndarray, selected=None) -> np.ndarray:
        """(bins, bins) counts of the (FL, FH) pairs of every voxel (`selected`: of those it
        marks): inner voxels on the diagonal from their values, then the boundary pairs."""
        inner = counts_2d(self.values, self.values, edges, selected, exclude=self.boundary)
        return inner + self.boundary_counts(edges, selected)

    def boundary_counts(self, edges: np.ndarray, selected=None) -> np.ndarray:
        chosen = None if selected is None else selected.reshape(-1)[self.index]
        return counts_2d(self.fl_boundary, self.fh_boundary, edges, chosen)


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


# Voxels binned or counted at a time: histograms of any volume in bounded memory. Their
# float64 work arrays (16 MiB) stay below glibc's largest mmap threshold (32 MiB), so they
# are reused from the heap instead of mapped afresh, a page fault per 4 KiB, every chunk.
CHUNK = 1 << 21
def bin_index(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin of each value for uniform edges as numpy's histograms bin them (left-closed,
    the last bin closed on the right), -1 outside: by arithmetic, and by a search of the
    edges only for the few values within round-off of an edge."""
    bins = len(edges) - 1
    lo, hi = float(edges[0]), float(edges[-1])
    f = (x.astype(np.float64) - lo) * (bins / (hi - lo))
    i = f.astype(np.int64)
    frac = f - i
    near = (frac < 1e-9) | (frac > 1.0 - 1e-9)
    if near.any():
        i[near] = np.searchsorted(edges, x[near], side="right") - 1
    np.minimum(i, bins - 1, out=i)          # the top edge belongs to the last bin
    i[(x < lo) | (x > hi) | ~np.isfinite(x)] = -1
    return i


def counts_2d(fl: np.ndarray, fh: np.ndarray, edges: np.ndarray, mask=None, exclude=None) -> np.ndarray:
    """(bins, bins) int64 counts of (FL, FH) pairs: np.histogram2d's result, chunk by chunk
    (flat views; no copy of the volume). `mask`: only the pairs it marks; `exclude`: not the
    pairs it marks."""
    bins = len(edges) - 1
    counts = np.zeros(bins * bins, np.int64)
    fl, fh = fl.reshape(-1), fh.reshape(-1)
    m = None if mask is None else mask.reshape(-1)
    x = None if exclude is None else exclude.reshape(-1)
    for start in range(0, fl.size, CHUNK):
        sl = slice(start, start + CHUNK)
        a, b = bin_index(fl[sl], edges), bin_index(fh[sl], edges)
        keep = (a >= 0) & (b >= 0)
        if m is not None:
            keep &= m[sl]
        if x is not None:
            keep &= ~x[sl]
        counts += np.bincount((a * bins + b)[keep], minlength=bins * bins)
    return counts.reshape(bins, bins)


SLAB_VOXELS = 1 << 22   # voxels per slab: a 512x512 CT goes 16 slices at a time (at least the reach, 18 at 2 mm)


def classify(grid: Grid, settings: LHSettings | None = None, progress=None, tracker=None,
             slab_voxels: int = SLAB_VOXELS) -> LHResult:
    """FL and FH for every voxel of the grid, slab by slab along the slices (SlabPlan): each
    voxel's gradient is computed once, and a slab's tracks see every voxel they can reach,
    so the result does not depend on the slab size. `tracker` tracks one slab's boundary
    voxels (default: NumpyTracker, the reference; the Blender layer offers one on the GPU).
    `progress(fraction)` is called between stages; raising from it cancels (Esc)."""
    s = settings or LHSettings()
    if s.method not in METHODS:
        raise ValueError(f"unknown LH method {s.method!r}; choose region or gradient")
    report = progress or (lambda f: None)
    tracker = tracker or NumpyTracker()
    # Read only (inner voxels keep their value): the grid's own array where it is contiguous float32.
    values = np.ascontiguousarray(grid.sanitized(), dtype=np.float32)
    spacing = grid.spacing_mm
    thresholds, cut, floor = _thresholds(values, spacing, s)
    plan = SlabPlan.make(values.shape, spacing, s, slab_voxels)
    boundary = np.zeros(values.shape, bool)
    # A tracker with its own copy of each window (the GPU's texture) frees it once copied:
    # then one window buffer serves, the next slab's filters waiting for the copy.
    single = bool(getattr(tracker, "copies_field", False))
    capacity = max(hi - lo for lo, hi in (plan.window(n, values.shape[2]) for n in range(plan.count)))
    window = _FieldWindow(values, spacing, s.sigma_mm, getattr(tracker, "allocate_field", None),
                          capacity if single else 0)
    eps = s.track.epsilon if s.track.epsilon is not None else thresholds["gradient"]
    index_type = np.int32 if values.size < 2 ** 31 else np.int64
    index, fl_boundary, fh_boundary = [], [], []   # per slab: the boundary voxels' pairs
    try:
        with ThreadPoolExecutor(max_workers=1) as pool:
            prepared = pool.submit(_prepare, window, plan, 0, s, cut, floor)
            for n in range(plan.count):
                field, core_boundary, (a, b), (lo, hi) = prepared.result()
                if n + 1 < plan.count:            # the next slab's filters run while this one tracks
                    prepared = pool.submit(_prepare, window, plan, n + 1, s, cut, floor)
                boundary[:, :, a:b] = core_boundary
                step = (lambda f, n=n: report((n + f) / plan.count))
                released = (lambda generation=window.generation: window.release(generation))
                extra = {"released": released} if single else {}
                try:
                    fl_seeds, fh_seeds = tracker(field, core_boundary, a - lo, spacing, eps, s.track, step,
                                                 origin=lo, **extra)
                finally:
                    released()        # at the latest now (the next slab's filters wait for it)
                fl_boundary.append(fl_seeds)
                fh_boundary.append(fh_seeds)
                at = np.flatnonzero(core_boundary)
                # Slab (i, j, k - a) -> volume (i, j, k), in C order: (i * ny + j) * nz + k.
                index.append((at // (b - a) * values.shape[2] + at % (b - a) + a).astype(index_type))
                report((n + 1) / plan.count)
    finally:
        window.close()
    return LHResult(values, boundary, np.concatenate(index), np.concatenate(fl_boundary),
                    np.concatenate(fh_boundary), s, thresholds, tracker.device)


@dataclass
class SlabPlan:
    """Slabs of whole slices (the last axis) and how far beyond its slab a track can read:
    a Heun step moves at most step_mm along any axis, so max_steps + 1 steps (the last
    one's probe) plus one trilinear neighbour bound it."""
    bounds: list          # [(a, b)] slice ranges of the slabs
    reach: int            # slices a track can read beyond its slab
    count: int

    @classmethod
    def make(cls, shape, spacing_mm, s: LHSettings, slab_voxels: int) -> "SlabPlan":
        nz = shape[2]
        reach = int(np.ceil((s.track.max_steps + 1) * s.track.step_mm / spacing_mm[2])) + 1
        per_slab = max(reach, s.radius + 1, int(slab_voxels // max(shape[0] * shape[1], 1)))
        bounds = spans(0, nz, per_slab)
        return cls(bounds, reach, len(bounds))

    def window(self, n: int, nz: int) -> tuple[int, int]:
        a, b = self.bounds[n]
        return max(a - self.reach, 0), min(b + self.reach, nz)


FILTER_THREADS = 2   # numpy releases the GIL in its loops: a slab's filters run side by side
PIECE_SLICES = 8     # slices filtered at a time: the filters' work volumes hold a piece, not a slab


def pieces(a: int, b: int):
    """Slices [a, b) in pieces of at most PIECE_SLICES (read at each call: tests vary it)."""
    return spans(a, b, PIECE_SLICES)


class _FieldWindow:
    """The packed field (gradient and value) of a moving range of slices. Each slice's
    gradient is computed once, from its values and the kernel's reach beyond them (the
    result is the same as over the whole volume: edges are replicated at the volume's ends
    only). The filters of a slab (the three gradient components, the inner/boundary
    criterion) run on FILTER_THREADS threads in pieces of PIECE_SLICES slices, each thread
    with its own work volumes of one piece.

    Windows alternate between two reused buffers, so the one a tracker still reads is never
    overwritten by the next. With `capacity_slices` (a tracker that copies each window
    before it tracks, and says so by release()), one buffer of that many slices serves: the
    next window's filters run at once, but its slices go into the buffer only once the
    tracker has its copy, the overlap moved within the buffer first (one window of memory
    less: 272 MB for a 512x512 CT)."""

    def __init__(self, values, spacing_mm, sigma_mm, allocate=None, capacity_slices: int = 0):
        self.values, self.spacing, self.sigma = values, spacing_mm, sigma_mm
        self.allocate = allocate       # where the windows' memory comes from (the tracker's choice)
        nx, ny, nz = values.shape
        self.kernel_reach = max(1, int(np.ceil(3 * sigma_mm / spacing_mm[2]))) if nz > 1 else 0
        self.lo = self.hi = 0
        self.ws = Workspace()
        self.turn = 0
        self.field = None
        self.pool = ThreadPoolExecutor(max_workers=FILTER_THREADS)
        self._local = threading.local()
        self.single = capacity_slices > 0
        self.generation = -1           # the window last handed out
        self._free = threading.Event()  # single buffer: the last window's tracker has its copy
        self._free.set()
        self._lock = threading.Lock()
        if self.single:
            self._buffer = self.ws.array("field", (nx * ny * capacity_slices * 4,), allocate)

    def close(self):
        self.pool.shutdown()

    def release(self, generation: int):
        """The tracker of window `generation` has its own copy: the buffer may be reused (a
        release of an older window, which comes late, changes nothing)."""
        with self._lock:
            if generation == self.generation:
                self._free.set()

    def thread_workspace(self) -> Workspace:
        """The calling thread's own work volumes."""
        ws = getattr(self._local, "ws", None)
        if ws is None:
            ws = self._local.ws = Workspace()
        return ws

    def get(self, lo: int, hi: int, also=()) -> np.ndarray:
        """The field of slices [lo, hi); windows only move up (lo and hi never decrease).
        `also`: more work (callables) for the filter threads while they fill the window."""
        nx, ny, nz = self.values.shape
        if self.single:
            field = self._buffer[:nx * ny * (hi - lo) * 4].reshape(nx, ny, hi - lo, 4)
        else:
            self.turn ^= 1
            field = self.ws.array(f"field{self.turn}", (nx, ny, hi - lo, 4), self.allocate)
        start = max(lo, self.hi)
        writable = threading.Event()   # the window's memory may take its new slices
        previous, offset, overlap = self.field, lo - self.lo, (start - lo if self.field is not None else 0)

        def make_room():
            if self.single:
                self._free.wait()
                if overlap:
                    _move_overlap(previous, field, offset, overlap)
            elif overlap:
                field[:, :, :overlap] = previous[:, :, offset:offset + overlap]
            writable.set()
        tasks = [make_room]            # first: the other tasks may wait for it
        if start < hi:
            def value_channel():
                writable.wait()
                field[:, :, start - lo:, 3] = self.values[:, :, start:hi]

            def component(axis, p0, p1):
                # A piece's gradient from its values and the kernel's reach beyond them.
                ws = self.thread_workspace()
                a, b = max(p0 - self.kernel_reach, 0), min(p1 + self.kernel_reach, nz)
                chunk = ws.array("chunk", (nx, ny, b - a))
                chunk[...] = self.values[:, :, a:b]
                g = gradient_component_mm(chunk, self.spacing, self.sigma, axis, None, ws)
                writable.wait()
                field[:, :, p0 - lo:p1 - lo, axis] = g[:, :, p0 - a:p1 - a]
            tasks += [lambda axis=axis, p=p: component(axis, *p)
                      for p in pieces(start, hi) for axis in range(3)] + [value_channel]
        tasks += list(also)
        for done in [self.pool.submit(task) for task in tasks]:
            done.result()
        with self._lock:
            self.generation += 1
            if self.single:
                self._free.clear()     # in use until its tracker releases it
        self.field, self.lo, self.hi = field, lo, hi
        return field


MOVE_ROWS = 1024   # (i, j) rows of the window moved at a time (numpy copies each group once)


def _move_overlap(previous: np.ndarray, field: np.ndarray, offset: int, slices: int):
    """field[:, :, :slices] = previous[:, :, offset:offset + slices] where both are views of
    one buffer's start with different slice counts: row groups in the order in which no
    group overwrites a row not yet moved (forwards when rows shrink or stay, backwards when
    they grow); within a group numpy copies the overlapping source first."""
    src = previous.reshape(-1, previous.shape[2] * 4)
    dst = field.reshape(-1, field.shape[2] * 4)
    starts = list(range(0, src.shape[0], MOVE_ROWS))
    if dst.shape[1] > src.shape[1]:
        starts.reverse()
    for r in starts:
        dst[r:r + MOVE_ROWS, :slices * 4] = src[r:r + MOVE_ROWS, offset * 4:(offset + slices) * 4]


def _prepare(window: _FieldWindow, plan: SlabPlan, n: int, s: LHSettings, cut: float, floor: float):
    """Slab n's field window and its boundary voxels (the inner/boundary criterion)."""
    nz = window.values.shape[2]
    a, b = plan.bounds[n]
    lo, hi = plan.window(n, nz)
    nx, ny, _ = window.values.shape
    boundary = np.empty((nx, ny, b - a), bool)
    criteria = []
    if s.method == "region":
        def criterion(q0, q1):
            # The region deviation of slices [q0, q1) reads `radius` slices either side.
            ws = window.thread_workspace()
            r0, r1 = max(q0 - s.radius, 0), min(q1 + s.radius, nz)
            _, dev = region_deviation(window.values[:, :, r0:r1], s.radius, ws)
            np.greater(dev[:, :, q0 - r0:q1 - r0], cut, out=boundary[:, :, q0 - a:q1 - a])
        criteria = [lambda q=q: criterion(*q) for q in pieces(a, b)]
    field = window.get(lo, hi, also=criteria)
    for q0, q1 in pieces(a, b):
        mag = _magnitude(field[:, :, q0 - lo:q1 - lo], window.ws)
        piece = boundary[:, :, q0 - a:q1 - a]
        if s.method != "region":
            np.greater(mag, cut, out=piece)
        piece &= mag > floor   # a plateau has no direction to track along
    return field, boundary, (a, b), (lo, hi)


def _magnitude(field: np.ndarray, ws: Workspace) -> np.ndarray:
    """|gradient| of a packed field, in a work volume: the sum x^2 + y^2 + z^2 in that
    order, as numpy's sum over the channel axis gives it, without its 3-channel temporary."""
    mag = ws.array("magnitude", field.shape[:3])
    tmp = ws.array("magnitude_term", field.shape[:3])
    np.multiply(field[..., 0], field[..., 0], out=mag)
    for axis in (1, 2):
        np.multiply(field[..., axis], field[..., axis], out=tmp)
        mag += tmp
    return np.sqrt(mag, out=mag)


def _thresholds(values: np.ndarray, spacing, s: LHSettings):
    """The criterion's threshold (`cut`), the round-off floor and the record of both.
    Defaults: just above what noise alone gives, and a small fraction of the value range so
    that a noise-free volume still has inner voxels."""
    lo, hi = (values.min(), values.max()) if values.size else (np.float32(0), np.float32(0))
    value_range = float(hi - lo)
    noise = estimate_noise_sd(values)
    g_thr = s.gradient_threshold
    if g_thr is None:
        g_thr = max(4.0 * noise_gradient_sd(noise, spacing, s.sigma_mm),
                    0.002 * value_range / max(s.sigma_mm, 1e-6))
    thresholds = {"gradient": float(g_thr), "noise": noise}
    # Float round-off on a plateau is not a boundary: thresholds never go below this.
    floor = 1e-5 * max(float(hi), -float(lo), 1.0)   # the largest |value|, without a |values| copy
    if s.method == "gradient":
        return thresholds, max(g_thr, floor), floor
    r = s.r if s.r is not None else max(region_noise_threshold(noise, s.radius), 0.01 * value_range)
    thresholds["r"] = float(r)
    return thresholds, max(r, floor), floor


class NumpyTracker:
    """The reference tracker: track() over one slab's boundary voxels, in numpy."""
    device = "cpu"

    def __call__(self, field, boundary, z0: int, spacing_mm, epsilon: float, settings: TrackSettings,
                 progress=None, origin: int = 0):
        """FL and FH (float32) of the slab's boundary voxels, in the order of
        np.flatnonzero(boundary) (`boundary`: the slab's own slices, which begin at slice z0
        of `field`; `field` begins at slice `origin` of the volume, which tracks in float64
        window coordinates do not need: their round-off stays below float32's)."""
        seeds = np.argwhere(boundary).astype(np.float64)        # C order, as flatnonzero
        if not len(seeds):
            return np.zeros(0, np.float32), np.zeros(0, np.float32)
        seeds_in_field = seeds + np.array([0.0, 0.0, z0])
        report = progress or (lambda f: None)
        low = track(None, None, spacing_mm, seeds_in_field, -1.0, epsilon, settings,
                    lambda f: report(0.5 * f), field)
        high = track(None, None, spacing_mm, seeds_in_field, +1.0, epsilon, settings,
                     lambda f: report(0.5 + 0.5 * f), field)
        return np.minimum(low, high).astype(np.float32), np.maximum(low, high).astype(np.float32)
