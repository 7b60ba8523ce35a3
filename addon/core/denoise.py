"""Denoising before classification, numpy only at run time.

Methods (METHODS):
- "mlp": the patch MLP of Burger et al. (2012), made small (core/data/denoise_mlp.npz, trained
  by scripts/train_denoise_mlp.py): overlapping PATCH x PATCH patches of each axial slice at a
  stride, each patch's mean removed, the network's clean estimates averaged with a Gaussian
  weight. One model, trained at noise sd SIGMA_0 on images of random contrast: an image with
  noise sd s is scaled by SIGMA_0 / s before and by s / SIGMA_0 after, so the noise level is a
  parameter of the call, not of the model.
- "diffusion": Perona-Malik anisotropic diffusion in 3D with the voxel spacing in the
  differences (mm), an explicit scheme at a stable step.
- "gaussian": a separable Gaussian in mm.
- "nlm", "tv", "bilateral", "wavelet": scikit-image's non-local means, total variation
  (Chambolle), bilateral and wavelet (BayesShrink) filters, slice by slice. scikit-image is
  not bundled with the extension (it would bring scipy): these need it importable, and say so.

Values: every method works in float64 on the values as they are (HU, SUV); the MLP and
scikit-image's filters see them scaled by the noise sd (or the finite range) and shifted,
and the result is scaled back, so the full 16-bit range (and beyond) passes unchanged in
units. Non-finite voxels are filled with the median of the finite ones for the filter and
are non-finite again in the result (nothing is invented where there was no value).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .filters import estimate_noise_sd, gaussian_kernels, shift_sum, spans  # shared with LH classification

METHODS = ("mlp", "diffusion", "gaussian", "nlm", "tv", "bilateral", "wavelet")
SKIMAGE_METHODS = ("nlm", "tv", "bilateral", "wavelet")
MODEL_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "denoise_mlp.npz")


def _fill_non_finite(v: np.ndarray):
    bad = ~np.isfinite(v)
    if not bad.any():
        return v, None
    finite = v[~bad]
    fill = float(np.median(finite)) if finite.size else 0.0
    return np.where(bad, fill, v), bad


def _as_3d(values):
    v = np.asarray(values, np.float32)   # float32 input is not copied (a whole-body CT is 1 GB)
    if v.ndim == 2:
        return v[:, :, None], True
    if v.ndim != 3:
        raise ValueError(f"denoise takes a 2D image or a 3D volume, got {v.ndim} dimensions")
    return v, False


@dataclass
class DenoiseSettings:
    method: str = "mlp"
    noise_sd: float | None = None    # in the values' units; None: estimated from the data
    stride: int = 3                  # MLP patch stride (1 = every patch, slowest)
    iterations: int = 10             # diffusion
    kappa: float | None = None       # diffusion edge threshold, value units; default 2 noise sd
    sigma_mm: float | None = None    # gaussian; default one voxel


def denoise(values, spacing_mm=(1.0, 1.0, 1.0), settings: DenoiseSettings | None = None,
            progress=None) -> np.ndarray:
    """The denoised copy of a 2D image or 3D volume [i, j, k] (k: slices), float32.
    `progress(fraction)` is called between slices or iterations; raising from it cancels."""
    s = settings or DenoiseSettings()
    if s.method not in METHODS:
        raise ValueError(f"unknown denoising method {s.method!r}; choose one of {', '.join(METHODS)}")
    v, was_2d = _as_3d(values)
    spacing = np.broadcast_to(np.asarray(spacing_mm, float), (3,)).copy()
    if was_2d:
        spacing[2] = 1.0
    filled, bad = _fill_non_finite(v)
    report = progress or (lambda f: None)
    sd = s.noise_sd if s.noise_sd is not None else estimate_noise_sd(filled)
    if filled.size == 0 or np.ptp(filled) == 0 or not sd > 0:
        out = filled.copy()        # constant, empty or noise-free: nothing to remove
    elif s.method == "diffusion":
        out = perona_malik(filled, spacing, s.iterations, s.kappa if s.kappa else 2.0 * sd, report)
    elif s.method == "gaussian":
        out = gaussian(filled, spacing, s.sigma_mm if s.sigma_mm else float(spacing[:2].min()))
    else:
        per_slice = (lambda img: mlp_denoise(img, sd, s.stride)) if s.method == "mlp" else \
            (lambda img: skimage_denoise(img, s.method, sd))
        out = np.empty_like(filled)
        for k in range(filled.shape[2]):
            out[:, :, k] = per_slice(filled[:, :, k].astype(np.float64))
            report((k + 1) / filled.shape[2])
    if bad is not None:
        out = np.where(bad, np.nan, out)
    out = out.astype(np.float32, copy=False)
    return out[:, :, 0] if was_2d else out


# ---------------------------------------------------------------- classical

def gaussian(values: np.ndarray, spacing_mm, sigma_mm: float) -> np.ndarray:
    out = np.asarray(values, np.float32)
    for axis in range(3):
        if out.shape[axis] > 1:
            g, _ = gaussian_kernels(sigma_mm / float(spacing_mm[axis]))
            out = shift_sum(out, g, axis)
    return out.copy() if np.shares_memory(out, values) else out   # never the caller's array


DIFFUSION_BLOCK_VOXELS = 1 << 18   # voxels per block of an iteration (float64 work arrays of ~2 MB)


def perona_malik(values: np.ndarray, spacing_mm, iterations: int, kappa: float, progress=None,
                 block_voxels: int = DIFFUSION_BLOCK_VOXELS) -> np.ndarray:
    """Perona-Malik diffusion, conductance exp(-(|dI/dx| / kappa)^2) per face, where dI/dx is
    the difference over the face divided by the spacing (value/mm; kappa is then in value/mm
    times 1 mm). Explicit step dt = 0.9 / (2 sum 1/h^2) (stable for conductance <= 1).
    Each iteration goes block by block (rows by slices, all columns), in float64 within a
    block (one row and one slice either side read), into a second float32 volume: two volumes
    in all, however large. Blocks of about block_voxels keep the work arrays in the cache:
    512x512 slabs of 8 slices (16 MB arrays) took 1.4x the time per voxel of 256^3's blocks."""
    h = np.asarray(spacing_mm, float)
    u = np.array(values, np.float32)
    axes = [a for a in range(3) if u.shape[a] > 1]
    if not axes:
        return u
    dt = 0.9 / (2.0 * sum(1.0 / h[a] ** 2 for a in axes))
    nx, ny, nz = u.shape
    side = max(1, int(np.sqrt(block_voxels / ny)))   # rows and slices per block, alike
    rows, slices = spans(0, nx, side), spans(0, nz, side)
    nxt = np.empty_like(u)
    for it in range(iterations):
        for a, b in slices:
            for c, d in rows:
                (c0, c1), (a0, a1) = (max(c - 1, 0), min(d + 1, nx)), (max(a - 1, 0), min(b + 1, nz))
                block = u[c0:c1, :, a0:a1].astype(np.float64)
                inner = (slice(c - c0, d - c0), slice(None), slice(a - a0, b - a0))
                nxt[c:d, :, a:b] = block[inner] + dt * _diffusion_change(block, h, axes, kappa)[inner]
        u, nxt = nxt, u
        if progress is not None:
            progress((it + 1) / iterations)
    return u


def _diffusion_change(u: np.ndarray, h, axes, kappa: float) -> np.ndarray:
    """The divergence of the flux in a block, no flux through its faces: exact for every
    slice but a block's first and last where those are not the volume's own."""
    change = np.zeros_like(u)
    for a in axes:
        if u.shape[a] < 2:
            continue
        grad = np.diff(u, axis=a) / h[a]             # on the faces between voxels
        flux = np.exp(-(grad / kappa) ** 2) * grad / h[a]
        pad = [(0, 0)] * 3
        pad[a] = (1, 1)
        f = np.pad(flux, pad)                        # no flux through the block's faces
        sl_hi = [slice(None)] * 3
        sl_lo = [slice(None)] * 3
        sl_hi[a], sl_lo[a] = slice(1, None), slice(None, -1)
        change += f[tuple(sl_hi)] - f[tuple(sl_lo)]
    return change


def skimage_denoise(img: np.ndarray, method: str, noise_sd: float) -> np.ndarray:
    """One slice through scikit-image, scaled to [0, 1] by its range and back."""
    try:
        from skimage import restoration
    except ImportError as e:
        raise ValueError(f"denoising method {method!r} needs scikit-image, which is not installed "
                         f"here; use mlp, diffusion or gaussian") from e
    lo, hi = float(img.min()), float(img.max())
    span = hi - lo
    if span <= 0:
        return img.copy()
    x = (img - lo) / span
    sd = noise_sd / span
    if method == "nlm":
        y = restoration.denoise_nl_means(x, patch_size=5, patch_distance=6, h=0.8 * sd, sigma=sd, fast_mode=True)
    elif method == "tv":
        y = restoration.denoise_tv_chambolle(x, weight=sd)
    elif method == "bilateral":
        y = restoration.denoise_bilateral(x, sigma_color=2.0 * sd, sigma_spatial=1.5)
    else:
        y = restoration.denoise_wavelet(x, sigma=sd, method="BayesShrink", mode="soft", rescale_sigma=True)
    return y * span + lo


# ---------------------------------------------------------------- the patch MLP

_model_cache: dict = {}


def load_model(path: str = MODEL_PATH) -> dict:
    if path not in _model_cache:
        if not os.path.isfile(path):
            raise ValueError(f"the MLP denoiser's weights are missing: {path}")
        with np.load(path) as z:
            m = {k: z[k] for k in z.files}
        layers = sorted(int(k[1:]) for k in m if k.startswith("w"))
        _model_cache[path] = {"patch": int(m["patch"]), "sigma_0": float(m["sigma_0"]),
                              "layers": [(m[f"w{i}"].astype(np.float32), m[f"b{i}"].astype(np.float32))
                                         for i in layers]}
    return _model_cache[path]


def _patch_weight(p: int) -> np.ndarray:
    """The Gaussian weight of a patch's pixels when overlapping estimates are averaged."""
    x = np.arange(p) - (p - 1) / 2
    g = np.exp(-0.5 * (x / (p / 4)) ** 2)
    return np.outer(g, g).astype(np.float32)


def _starts(n: int, p: int, stride: int) -> np.ndarray:
    """Patch origins along one axis: every `stride`, plus the last one flush with the edge."""
    s = list(range(0, n - p + 1, stride))
    if s[-1] != n - p:
        s.append(n - p)
    return np.array(s)


def mlp_denoise(img: np.ndarray, noise_sd: float, stride: int = 3, model: dict | None = None) -> np.ndarray:
    """One 2D image through the patch MLP (see the module notes). Images smaller than a
    patch are padded by reflection (edge values where reflection cannot reach)."""
    m = model or load_model()
    p = m["patch"]
    img = np.asarray(img, np.float64)
    h, w = img.shape
    ph, pw = max(p - h, 0), max(p - w, 0)
    if ph or pw:
        mode = "reflect" if h > 1 and w > 1 and ph < h and pw < w else "edge"
        img = np.pad(img, ((0, ph), (0, pw)), mode=mode)
    scale = m["sigma_0"] / noise_sd
    centre = float(np.median(img))
    x = ((img - centre) * scale).astype(np.float32)
    H, W = x.shape
    si, sj = _starts(H, p, stride), _starts(W, p, stride)
    windows = np.lib.stride_tricks.sliding_window_view(x, (p, p))[si][:, sj]   # (ni, nj, p, p)
    patches = windows.reshape(-1, p * p)
    mean = patches.mean(axis=1, keepdims=True)
    y = patches - mean
    for n, (wgt, b) in enumerate(m["layers"]):
        y = y @ wgt + b
        if n + 1 < len(m["layers"]):
            np.maximum(y, 0.0, out=y)
    est = (y + mean).reshape(len(si), len(sj), p, p)
    weight = _patch_weight(p)
    acc = np.zeros((H, W), np.float32)
    norm = np.zeros((H, W), np.float32)
    for di in range(p):
        rows = si + di
        for dj in range(p):
            cols = sj + dj
            acc[np.ix_(rows, cols)] += weight[di, dj] * est[:, :, di, dj]
            norm[np.ix_(rows, cols)] += weight[di, dj]
    out = acc / norm / scale + centre
    return out[:h, :w]
