"""Filters and the noise estimate shared by LH classification (lh.py) and denoising
(denoise.py), in numpy alone (the extension bundles no scipy): separable kernels applied as
shifted sums, the derivative of Gaussian in value units per millimetre, box means, the
region-space deviation of the second LH paper (eq. 3-5), a robust noise sd."""
from __future__ import annotations

import numpy as np


class Workspace:
    """Reused float32 volumes by name. Slab-by-slab work (lh.classify) asks for the same
    few volumes again and again: fresh large arrays cost a page fault per page each time,
    which on some machines outweighs the arithmetic many times over."""

    def __init__(self):
        self._flat = {}

    def array(self, name: str, shape, allocate=None) -> np.ndarray:
        """A contiguous float32 array of `shape` (contents undefined) backed by the buffer
        `name`, which grows when needed and is reused otherwise. `allocate(n)` gives the
        buffer's flat float32 memory where it must come from elsewhere (the GPU tracker's
        upload buffers)."""
        n = int(np.prod(shape))
        flat = self._flat.get(name)
        if flat is None or flat.size < n:
            self._flat.pop(name, None)   # the old buffer goes before the new one is made
            flat = self._flat[name] = (allocate or _plain_float32)(n)
        return flat[:n].reshape(shape)


def spans(start: int, stop: int, size: int) -> list:
    """[start, stop) in consecutive (a, b) ranges of at most `size` (slabs, pieces, blocks)."""
    return [(a, min(a + size, stop)) for a in range(start, stop, size)]


def _plain_float32(n: int) -> np.ndarray:
    return np.empty(n, np.float32)


def _scratch(ws, name, shape):
    return np.empty(shape, np.float32) if ws is None else ws.array(name, shape)


def shift_sum(a: np.ndarray, kernel: np.ndarray, axis: int, out=None, scratch=None) -> np.ndarray:
    """1D correlation along one axis with edge replication: out[i] = sum_k w[k] a[clamp(i + k - r)],
    as sums of shifted views accumulated in place (kernels are short: radius 3-4 sigma), never
    a padded copy. `out` and `scratch` (float32, a's shape, not a itself) may be given: large
    fresh arrays cost a page fault per page, more than the arithmetic on some machines.

    A symmetric kernel (Gaussian, box) or an antisymmetric one (its derivative) takes each
    pair of taps d and -d as one weight times a sum or difference of two views: three passes
    over the volume per pair instead of four. Measured here: the gradient 25-28% and the 3x3x3
    box mean 35-40% faster (256x256x161, 512x512x22), within 2e-7 of the tap-by-tap sums."""
    a = np.asarray(a, dtype=np.float32)
    kernel = np.asarray(kernel, dtype=np.float64)
    r = len(kernel) // 2
    n = a.shape[axis]
    out = np.empty(a.shape, dtype=np.float32) if out is None else out
    tmp = np.empty(a.shape, dtype=np.float32) if scratch is None else scratch
    sign = 1.0 if np.array_equal(kernel, kernel[::-1]) else -1.0 if np.array_equal(kernel, -kernel[::-1]) else 0.0
    if not sign or len(kernel) % 2 == 0:
        return _tap_by_tap(a, kernel, axis, out, tmp)
    along = _along(a.ndim, axis)
    combine = np.add if sign > 0 else np.subtract
    first, last = a[along(slice(0, 1))], a[along(slice(n - 1, n))]
    if kernel[r]:
        np.multiply(a, np.float32(kernel[r]), out=out)
    else:
        out.fill(0.0)   # a derivative's centre: no tap there, as in _tap_by_tap
    for d in range(1, r + 1):
        w = np.float32(kernel[r + d])   # the tap a[i + d]; a[i - d] has sign * w
        if w == 0:
            continue
        # Every voxel the same arithmetic, w * (a[i + d] +- a[i - d]), whether it lies inside
        # (views) or within d of an end (clamped indices): a filter over a piece of a volume
        # gives the same bits as over the whole.
        if 2 * d < n:
            inner = tmp[along(slice(d, n - d))]
            combine(a[along(slice(2 * d, n))], a[along(slice(0, n - 2 * d))], out=inner)
            inner *= w
            out[along(slice(d, n - d))] += inner
            ends = [(slice(0, d), a[along(slice(d, 2 * d))], first),
                    (slice(n - d, n), last, a[along(slice(n - 2 * d, n - d))])]
        else:   # an axis shorter than the pair's reach: clamped indices
            i = np.arange(n)
            ends = [(slice(0, n), a.take(np.minimum(i + d, n - 1), axis), a.take(np.maximum(i - d, 0), axis))]
        for where, plus, minus in ends:
            pair = combine(plus, minus)
            pair *= w
            out[along(where)] += pair
    return out


def _along(ndim: int, axis: int):
    def along(sl):
        index = [slice(None)] * ndim
        index[axis] = sl
        return tuple(index)
    return along


def _tap_by_tap(a, kernel, axis, out, tmp):
    """shift_sum for any kernel: each tap a shifted view times its weight."""
    r = len(kernel) // 2
    n = a.shape[axis]
    along = _along(a.ndim, axis)
    out.fill(0.0)
    first, last = a[along(slice(0, 1))], a[along(slice(n - 1, n))]
    for k, w in enumerate(kernel):
        if w != 0:
            _add_tap(a, np.float32(w), k - r, along, n, out, tmp, first, last)
    return out


def _add_tap(a, w, d, along, n, out, tmp, first, last):
    """out[i] += w * a[clamp(i + d)]."""
    d = min(max(d, -n), n)   # beyond the ends every voxel reads the end voxel
    if d >= 0:
        src, dst, edge, edge_value = along(slice(d, n)), along(slice(0, n - d)), along(slice(n - d, n)), last
    else:
        src, dst, edge, edge_value = along(slice(0, n + d)), along(slice(-d, n)), along(slice(0, -d)), first
    scratch = tmp[dst]
    np.multiply(a[src], w, out=scratch)
    out[dst] += scratch
    if d:
        out[edge] += w * edge_value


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


def gradient_mm(values: np.ndarray, spacing_mm, sigma_mm: float = 1.0, ws: Workspace | None = None) -> np.ndarray:
    """Derivative-of-Gaussian gradient (value units per mm), shape (3, *values.shape).
    sigma_mm is isotropic in world units; per axis it becomes sigma_mm / spacing. Three
    separable passes per component through two work volumes (from `ws` when given; the
    result is then one of its volumes too, valid until the next call)."""
    v = np.asarray(values, dtype=np.float32)
    grads = _scratch(ws, "gradient", (3,) + v.shape)
    for axis in range(3):
        gradient_component_mm(v, spacing_mm, sigma_mm, axis, grads[axis], ws)
    return grads


def gradient_component_mm(values: np.ndarray, spacing_mm, sigma_mm: float, axis: int, out: np.ndarray | None,
                          ws: Workspace | None = None) -> np.ndarray:
    """One component of gradient_mm, into `out` (the components are independent: threads
    with a Workspace each may compute them side by side). `out=None`: into one of the two
    work volumes, valid until the workspace's next use (no third volume)."""
    v = np.asarray(values, dtype=np.float32)
    work = [_scratch(ws, f"work{n}", v.shape) for n in range(2)]
    if v.shape[axis] == 1:
        out = work[0] if out is None else out
        out.fill(0.0)
        return out  # no extent along this axis: no derivative
    spacing = np.asarray(spacing_mm, float)
    kernels = [gaussian_kernels(sigma_mm / spacing[a] if v.shape[a] > 1 else 0.0) for a in range(3)]
    scratch = _scratch(ws, "scratch", v.shape)
    passes = [(other, kernels[other][1] if other == axis else kernels[other][0])
              for other in range(3) if v.shape[other] > 1 or other == axis]
    src = v
    for n, (other, kernel) in enumerate(passes):
        last = n == len(passes) - 1
        dst = out if last and out is not None else work[n % 2]
        src = shift_sum(src, kernel, other, out=dst, scratch=scratch)
    src /= np.float32(spacing[axis])
    return src


def box_mean(values: np.ndarray, radius: int, ws: Workspace | None = None) -> np.ndarray:
    """Mean over the (2r+1)^3 neighbourhood (edges replicated): three separable passes of
    a uniform kernel, in float32 like every filter here."""
    kernel = np.full(2 * radius + 1, 1.0 / (2 * radius + 1))
    v = np.asarray(values, dtype=np.float32)
    work = [_scratch(ws, f"work{n}", v.shape) for n in range(2)]   # the gradient's: one set per thread
    scratch = _scratch(ws, "scratch", v.shape)
    out = v
    for axis in range(3):
        out = shift_sum(out, kernel, axis, out=work[axis % 2], scratch=scratch)
    return out


def region_deviation(values: np.ndarray, radius: int = 1, ws: Workspace | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Paper equations 3 and 4: the neighbourhood mean m and the mean absolute deviation v
    of the voxel and its neighbours within `radius` voxels (a (2r+1)^3 cube)."""
    v = np.asarray(values, dtype=np.float32)
    m = box_mean(v, radius, ws)
    p = _scratch(ws, "padded", tuple(n + 2 * radius for n in v.shape))
    _pad_edge_into(v, radius, p)
    dev = _scratch(ws, "deviation", v.shape)
    dev.fill(0.0)
    tmp = _scratch(ws, "scratch", v.shape)   # one scratch volume: no temporaries per shift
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


def _pad_edge_into(v: np.ndarray, r: int, p: np.ndarray):
    """p = np.pad(v, r, mode="edge"), written into p."""
    nx, ny, nz = v.shape
    p[r:r + nx, r:r + ny, r:r + nz] = v
    p[:r, r:r + ny, r:r + nz] = v[:1]
    p[r + nx:, r:r + ny, r:r + nz] = v[-1:]
    p[:, :r, r:r + nz] = p[:, r:r + 1, r:r + nz]
    p[:, r + ny:, r:r + nz] = p[:, r + ny - 1:r + ny, r:r + nz]
    p[:, :, :r] = p[:, :, r:r + 1]
    p[:, :, r + nz:] = p[:, :, r + nz - 1:r + nz]


# ---------------------------------------------------------------- tracking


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
