"""Denoising (core/denoise.py): each method removes noise, hard cases stay finite, and
the values keep their units."""
import numpy as np
import pytest

from petct_fusion.addon.core import denoise
from petct_fusion.addon.core.denoise import DenoiseSettings


def _psnr(a, b, span):
    return 10 * np.log10(span ** 2 / np.mean((a - b) ** 2))


def _slice(air=False):
    """A piecewise smooth 96x96 'CT slice' in HU: soft tissue (40 HU) in fat (-100 HU), or
    in air (-1000 HU) for CT's own contrast, a 700 HU 'bone', noise sd 40 HU."""
    i, j = np.meshgrid(np.arange(96.0), np.arange(96.0), indexing="ij")
    clean = np.full((96, 96), -1000.0 if air else -100.0)
    clean[(i - 48) ** 2 / 40 ** 2 + (j - 48) ** 2 / 30 ** 2 < 1] = 40.0
    clean[(i - 40) ** 2 + (j - 55) ** 2 < 64] = 700.0 if air else 120.0
    clean += 0.5 * (i - 48)
    noisy = clean + np.random.default_rng(3).normal(0, 40.0, clean.shape)
    return clean, noisy


@pytest.fixture(scope="module")
def noisy_slice():
    return _slice()


@pytest.mark.parametrize("method", ["mlp", "diffusion", "gaussian"])
def test_bundled_methods_raise_psnr(noisy_slice, method):
    clean, noisy = noisy_slice
    out = denoise.denoise(noisy, (1.0, 1.0, 1.0), DenoiseSettings(method=method, noise_sd=40.0))
    assert out.shape == noisy.shape and out.dtype == np.float32
    gain = _psnr(out, clean, 2000.0) - _psnr(noisy, clean, 2000.0)
    assert gain > 3.0, gain


@pytest.mark.parametrize("method", ["mlp", "diffusion"])
def test_edge_preserving_methods_handle_air_to_bone_contrast(method):
    """Edges of 25-40 noise sd (air to tissue, tissue to bone): still a clear gain."""
    clean, noisy = _slice(air=True)
    out = denoise.denoise(noisy, (1.0, 1.0, 1.0), DenoiseSettings(method=method, noise_sd=40.0))
    assert _psnr(out, clean, 2000.0) - _psnr(noisy, clean, 2000.0) > 3.0


def test_scikit_image_methods_raise_psnr(noisy_slice):
    pytest.importorskip("skimage")
    clean, noisy = noisy_slice
    for method in denoise.SKIMAGE_METHODS:
        out = denoise.denoise(noisy, settings=DenoiseSettings(method=method, noise_sd=40.0))
        assert _psnr(out, clean, 2000.0) > _psnr(noisy, clean, 2000.0) + 2.0, method


def test_noise_estimate_is_close_on_a_smooth_image(noisy_slice):
    _, noisy = noisy_slice
    assert denoise.estimate_noise_sd(noisy) == pytest.approx(40.0, rel=0.15)


def test_diffusion_keeps_edges_sharper_than_a_gaussian(noisy_slice):
    clean, noisy = noisy_slice
    vol = np.repeat(noisy[:, :, None], 3, axis=2)
    pm = denoise.denoise(vol, (1.0, 1.0, 2.0), DenoiseSettings(method="diffusion", noise_sd=40.0))
    ga = denoise.denoise(vol, (1.0, 1.0, 2.0), DenoiseSettings(method="gaussian", noise_sd=40.0, sigma_mm=1.5))
    edge = np.abs(np.diff(clean, axis=0)) > 100   # the body outline
    step_pm = np.abs(np.diff(pm[:, :, 1], axis=0))[edge].mean()
    step_ga = np.abs(np.diff(ga[:, :, 1], axis=0))[edge].mean()
    assert step_pm > step_ga


@pytest.mark.parametrize("method", ["mlp", "diffusion", "gaussian"])
def test_hard_cases(method):
    s = DenoiseSettings(method=method)
    const = np.full((20, 20, 3), 40.0)
    np.testing.assert_allclose(denoise.denoise(const, settings=s), const)      # nothing to remove
    tiny = np.random.default_rng(0).normal(0, 1, (3, 5))                        # smaller than a patch
    out = denoise.denoise(tiny, settings=DenoiseSettings(method=method, noise_sd=1.0))
    assert out.shape == tiny.shape and np.isfinite(out).all()
    with_nan = np.random.default_rng(1).normal(100, 5, (24, 24, 2))
    with_nan[3, 4, 0], with_nan[10, 10, 1] = np.nan, np.inf
    out = denoise.denoise(with_nan, settings=s)
    assert np.isnan(out[3, 4, 0]) and np.isnan(out[10, 10, 1])
    assert np.isfinite(np.delete(out.ravel(), [np.ravel_multi_index((3, 4, 0), out.shape),
                                             np.ravel_multi_index((10, 10, 1), out.shape)])).all()
    # The full 16-bit range: the values keep their units (no clipping to [0, 1]).
    wide = np.where(np.arange(32)[:, None] < 16, 0.0, 65535.0) * np.ones((32, 32))
    wide = wide + np.random.default_rng(2).normal(0, 300.0, wide.shape)
    out = denoise.denoise(wide, settings=DenoiseSettings(method=method, noise_sd=300.0))
    assert abs(np.median(out[:12]) - 0.0) < 300 and abs(np.median(out[20:]) - 65535.0) < 300


def test_unknown_method_and_missing_scikit_image_say_so(monkeypatch):
    with pytest.raises(ValueError, match="magic"):
        denoise.denoise(np.zeros((4, 4)), settings=DenoiseSettings(method="magic"))
    import builtins
    real_import = builtins.__import__

    def no_skimage(name, *a, **kw):
        if name.startswith("skimage"):
            raise ImportError(name)
        return real_import(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_skimage)
    noisy = np.random.default_rng(0).normal(0, 1, (16, 16))
    with pytest.raises(ValueError, match="scikit-image"):
        denoise.denoise(noisy, settings=DenoiseSettings(method="nlm", noise_sd=1.0))


def test_the_shipped_weights_are_small():
    import os
    assert os.path.getsize(denoise.MODEL_PATH) < 400_000
    m = denoise.load_model()
    assert m["patch"] ** 2 == m["layers"][0][0].shape[0] == m["layers"][-1][0].shape[1]


def test_diffusion_block_by_block_is_the_whole_volume_diffusion():
    """perona_malik goes block by block (rows by slices) into a second float32 volume (two
    volumes of memory): any block size gives the same volume, within float32 storage of the
    float64 diffusion of the whole volume at once; blocks of one voxel's row and slice too."""
    rng = np.random.default_rng(0)
    v = (rng.normal(0, 30, (40, 37, 29)) + 100 * (np.arange(29) > 14)).astype(np.float32)
    h, kappa = np.array([1.0, 1.0, 2.0]), 60.0
    whole = v.astype(np.float64)
    dt = 0.9 / (2.0 * np.sum(1.0 / h ** 2))
    for _ in range(10):
        whole += dt * denoise._diffusion_change(whole, h, [0, 1, 2], kappa)
    results = [denoise.perona_malik(v, h, 10, kappa, block_voxels=n) for n in (1, 37 * 4, 37 * 9, 1 << 30)]
    for got in results:
        assert got.dtype == np.float32
        np.testing.assert_array_equal(got, results[0])
        assert np.abs(got - whole).max() < 1e-6 * np.abs(whole).max() * 10
