"""Filters and the noise estimate shared by LH classification (lh.py) and denoising
(denoise.py), in numpy alone (the extension bundles no scipy): separable kernels applied as
shifted sums, the derivative of Gaussian in value units per millimetre, box means, the
region-space deviation of the second LH paper (eq. 3-5), a robust noise sd."""
from __future__ import annotations

import numpy as np


def shift_sum(a: np.ndarray, kernel: np.ndarray, axis: int) -> np.ndarray:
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
                out = shift_sum(out, kernel, other)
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
