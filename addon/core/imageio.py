"""Image comparison and encoding (SPEC 7), numpy only."""
from __future__ import annotations

import numpy as np


def compare(image: np.ndarray, reference: np.ndarray) -> dict:
    """RMSE, max abs error and PSNR of linear RGB images clipped to [0, 1] (SPEC 7)."""
    a = np.clip(np.asarray(image, float)[..., :3], 0, 1)
    b = np.clip(np.asarray(reference, float)[..., :3], 0, 1)
    if a.shape != b.shape:
        raise ValueError(f"image sizes differ: {a.shape} vs {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("image holds NaN or infinity")
    err = a - b
    rmse = float(np.sqrt(np.mean(err ** 2)))
    return {"rmse": rmse, "max_abs_error": float(np.abs(err).max()),
            "psnr_db": float(20 * np.log10(1.0 / rmse)) if rmse > 0 else float("inf")}


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer curve (Blender's Standard view): linear [0, 1] -> display [0, 1]."""
    x = np.clip(np.asarray(linear, float), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def write_png(linear_rgb, path: str):
    """Encode linear RGB with the sRGB curve (Standard view) and write an 8-bit PNG,
    verified and renamed into place (safe_write)."""
    from . import safe_write
    encoded = srgb_encode(np.asarray(linear_rgb, float)[..., :3])
    h, w = encoded.shape[:2]
    data = safe_write.png_bytes(np.round(encoded * 255.0).astype(np.uint8))
    safe_write.write_bytes(path, data, "image", lambda p: safe_write.check_png(p, w, h))
