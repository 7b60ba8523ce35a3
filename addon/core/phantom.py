"""Digital NEMA/IEC body phantom: CT in HU and PET in SUVbw, each on its own grid.

Geometry after NEMA NU 2 / IEC 61675-1: the body outline (a half-circle of 147 mm
radius over a 294 x 77 mm base with 77 mm rounded corners, 180 mm long inside, 3 mm
PMMA walls), the lung insert (51 mm cylinder along the axis) and six spheres of inner
diameter 10, 13, 17, 22, 28 and 37 mm on a 57.2 mm circle around it. All lengths in mm,
world LPS (x left, y posterior, z superior); the anterior is the rounded side (y < 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .filters import gaussian_kernels, shift_sum
from .grid import DEFAULT_BACKGROUND, DEFAULT_EMPTY_BELOW, Grid, scaled_affine

SPHERE_DIAMETERS_MM = (10.0, 13.0, 17.0, 22.0, 28.0, 37.0)
RING_RADIUS_MM = 57.2
BODY_RADIUS_MM = 147.0
BASE_DEPTH_MM = 77.0
CORNER_RADIUS_MM = 77.0
HALF_LENGTH_MM = 90.0
WALL_MM = 3.0
LUNG_RADIUS_MM = 25.5
SPHERE_PLANE_Z_MM = 20.0
SPHERE_WALL_MM = 1.0

HU = {"air": -1000.0, "pmma": 120.0, "water": 0.0, "lung": -700.0, "glass": 400.0}
PET_FWHM_MM = 6.5     # scanner-like resolution of a current clinical PET
CT_NOISE_HU = 10.0
PET_NOISE_FRACTION = 0.10  # standard deviation at background level


@dataclass
class Phantom:
    ct: Grid
    pet: Grid
    sphere_centres_mm: np.ndarray   # (6, 3)
    ratio: float

    def grids(self) -> dict[str, Grid]:
        """Modality key -> grid, as the renderers take them."""
        return {"ct": self.ct, "pet": self.pet}


def sphere_centres_mm() -> np.ndarray:
    angles = np.deg2rad(np.arange(6) * 60.0 + 30.0)
    return np.stack([RING_RADIUS_MM * np.cos(angles), RING_RADIUS_MM * np.sin(angles),
                     np.full(6, SPHERE_PLANE_Z_MM)], axis=1)


def body_inside_2d(x, y, grow_mm=0.0):
    """Inside the body outline (optionally grown by grow_mm, for the outer wall)."""
    r = BODY_RADIUS_MM + grow_mm
    upper = (y <= 0) & (x ** 2 + y ** 2 <= r ** 2)
    base_y = BASE_DEPTH_MM + grow_mm
    cr = CORNER_RADIUS_MM + grow_mm
    in_rect = (y > 0) & (y <= base_y) & (np.abs(x) <= r)
    # Rounded base corners: outside the quarter circles of radius cr.
    cx = BODY_RADIUS_MM - CORNER_RADIUS_MM
    corner = (np.abs(x) > cx) & (y > BASE_DEPTH_MM - CORNER_RADIUS_MM)
    in_corner = (np.abs(x) - cx) ** 2 + (y - (BASE_DEPTH_MM - CORNER_RADIUS_MM)) ** 2 <= cr ** 2
    return upper | (in_rect & (~corner | in_corner))


def bounding_box_mm(margin_mm=6.0):
    r = BODY_RADIUS_MM + WALL_MM + margin_mm
    lo = np.array([-r, -r, -(HALF_LENGTH_MM + WALL_MM + margin_mm)])
    hi = np.array([r, BASE_DEPTH_MM + WALL_MM + margin_mm, HALF_LENGTH_MM + WALL_MM + margin_mm])
    return lo, hi


def _axes(lo, hi, spacing):
    n = np.maximum(1, np.floor((hi - lo) / spacing).astype(int))
    origin = lo + 0.5 * ((hi - lo) - (n - 1) * spacing)  # centre the grid in the box
    return [origin[a] + np.arange(n[a]) * spacing[a] for a in range(3)], origin


def label_volume(xs, ys, zs):
    """Material label per voxel centre: 0 air, 1 pmma, 2 water, 3 lung, 4 glass, 5 sphere fill."""
    x2, y2 = np.meshgrid(xs, ys, indexing="ij")
    inner = body_inside_2d(x2, y2)
    outer = body_inside_2d(x2, y2, WALL_MM)
    lung = x2 ** 2 + y2 ** 2 <= LUNG_RADIUS_MM ** 2
    lab = np.zeros((len(xs), len(ys), len(zs)), np.uint8)
    z_in = np.abs(zs) <= HALF_LENGTH_MM
    z_wall = np.abs(zs) <= HALF_LENGTH_MM + WALL_MM
    lab[:, :, z_wall] = np.where(outer, 1, 0)[:, :, None]
    slab = np.where(inner, 2, np.where(outer, 1, 0)).astype(np.uint8)
    slab = np.where(lung & inner, 3, slab).astype(np.uint8)
    lab[:, :, z_in] = slab[:, :, None]
    for centre, d in zip(sphere_centres_mm(), SPHERE_DIAMETERS_MM):
        r_out = d / 2 + SPHERE_WALL_MM
        sel = [np.nonzero(np.abs(ax - c) <= r_out + 1e-9)[0] for ax, c in zip((xs, ys, zs), centre)]
        if any(len(s) == 0 for s in sel):
            continue
        gx, gy, gz = np.meshgrid(xs[sel[0]] - centre[0], ys[sel[1]] - centre[1],
                                 zs[sel[2]] - centre[2], indexing="ij")
        dist = np.sqrt(gx ** 2 + gy ** 2 + gz ** 2)
        block = lab[np.ix_(*sel)]
        block = np.where(dist <= r_out, 4, block)
        block = np.where(dist <= d / 2, 5, block)
        lab[np.ix_(*sel)] = block
    return lab


def gaussian_blur(vol, sigma_vox):
    """Separable Gaussian blur (numpy only, zero outside), sigma per axis in voxels."""
    out = vol.astype(np.float32)
    for axis, s in enumerate(sigma_vox):
        if s <= 0:
            continue
        radius = int(np.ceil(3 * s))
        k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / s) ** 2)
        k /= k.sum()
        padded = np.pad(out, [(radius, radius) if a == axis else (0, 0) for a in range(3)])
        acc = np.zeros_like(out)
        n = out.shape[axis]
        for t, w in enumerate(k):
            acc += w * np.take(padded, np.arange(t, t + n), axis=axis)
        out = acc
    return out


def make_phantom(ct_spacing_mm=(1.0, 1.0, 1.0), pet_spacing_mm=(4.0, 4.0, 4.0), ratio=4.0,
                 seed=0, pet_offset_mm=(0.0, 0.0, 0.0), noise=True) -> Phantom:
    """Build the phantom. pet_offset_mm moves the PET field (e.g. partly outside the CT)."""
    rng = np.random.default_rng(seed)
    lo, hi = bounding_box_mm()
    ct_sp = np.asarray(ct_spacing_mm, float)
    (xs, ys, zs), ct_origin = _axes(lo, hi, ct_sp)
    lab = label_volume(xs, ys, zs)
    hu_of = np.array([HU["air"], HU["pmma"], HU["water"], HU["lung"], HU["glass"], HU["water"]],
                     np.float32)
    hu = hu_of[lab]
    if noise:
        hu += rng.normal(0.0, CT_NOISE_HU, hu.shape).astype(np.float32)
    ct = Grid(hu, scaled_affine(ct_sp, ct_origin), "ct", "HU",
              background=DEFAULT_BACKGROUND["ct"], empty_below=DEFAULT_EMPTY_BELOW["ct"])

    # PET: activity on a grid twice as fine, blurred, then averaged to the PET voxels
    # (partial volume as a scanner has it).
    pet_sp = np.asarray(pet_spacing_mm, float)
    off = np.asarray(pet_offset_mm, float)
    (pxs, pys, pzs), pet_origin = _axes(lo + off, hi + off, pet_sp)
    fine_sp = pet_sp / 2
    fx = (pxs[:, None] + np.array([-0.25, 0.25]) * pet_sp[0]).ravel()
    fy = (pys[:, None] + np.array([-0.25, 0.25]) * pet_sp[1]).ravel()
    fz = (pzs[:, None] + np.array([-0.25, 0.25]) * pet_sp[2]).ravel()
    flab = label_volume(fx, fy, fz)
    suv_of = np.array([0.0, 0.0, 1.0, 0.0, 0.0, ratio], np.float32)
    fine = gaussian_blur(suv_of[flab], (PET_FWHM_MM / 2.3548) / fine_sp)
    n = fine.shape
    suv = fine.reshape(n[0] // 2, 2, n[1] // 2, 2, n[2] // 2, 2).mean(axis=(1, 3, 5))
    if noise:
        sd = PET_NOISE_FRACTION * np.sqrt(np.maximum(suv, 0.0))
        suv = np.maximum(suv + rng.normal(0.0, 1.0, suv.shape) * sd, 0.0).astype(np.float32)
    pet = Grid(suv, scaled_affine(pet_sp, pet_origin), "pet", "SUVbw",
               background=DEFAULT_BACKGROUND["pet"], empty_below=DEFAULT_EMPTY_BELOW["pet"])
    return Phantom(ct, pet, sphere_centres_mm(), ratio)


# ---------------------------------------------------------------- a head: PET brain in a CT skull

HEAD_SEMI_AXES_MM = (72.0, 92.0, 88.0)   # left-right, anterior-posterior, inferior-superior
SKULL_MM = (5.0, 11.0)                    # the skull from 5 to 11 mm inside the skin surface


def _ellipsoid_depth_mm(x, y, z, semi_axes):
    """Approximate depth (mm) below the ellipsoid's surface (negative outside)."""
    r = np.sqrt((x / semi_axes[0]) ** 2 + (y / semi_axes[1]) ** 2 + (z / semi_axes[2]) ** 2)
    return (1.0 - r) * min(semi_axes)


def head_phantom(ct_spacing_mm=(1.5, 1.5, 1.5), pet_spacing_mm=(3.0, 3.0, 3.0), seed=0):
    """CT: a scalp of soft tissue (40 HU) over a skull (1200 HU) around the brain (35 HU),
    with lateral ventricles (5 HU), in air; PET (SUVbw): cortex 8 (the 6 mm under the skull),
    white matter 3, ventricles 0.3, scalp 0.8, blurred to the scanner's resolution. For the
    paper's figure of PET brain in CT skull; (CT grid, PET grid)."""
    rng = np.random.default_rng(seed)
    half = np.array(HEAD_SEMI_AXES_MM) + 8.0

    def axes(spacing):
        sp = np.asarray(spacing, float)
        n = np.ceil(2 * half / sp).astype(int) + 1
        origin = -(n - 1) * sp / 2
        grid_axes = [origin[a] + sp[a] * np.arange(n[a]) for a in range(3)]
        return np.meshgrid(*grid_axes, indexing="ij"), origin, sp

    def tissue_depth(x, y, z):
        return _ellipsoid_depth_mm(x, y, z, HEAD_SEMI_AXES_MM)

    def ventricles(x, y, z):
        return sum(((x - s) / 9.0) ** 2 + ((y + 5.0) / 30.0) ** 2 + ((z - 10.0) / 14.0) ** 2 < 1 for s in (-12.0, 12.0))

    (x, y, z), ct_origin, ct_sp = axes(ct_spacing_mm)
    d = tissue_depth(x, y, z)
    hu = np.where(d < 0, -1000.0, 40.0)
    hu = np.where((d >= SKULL_MM[0]) & (d < SKULL_MM[1]), 1200.0, hu)
    hu = np.where(d >= SKULL_MM[1], 35.0, hu)
    hu = np.where((d >= SKULL_MM[1]) & (ventricles(x, y, z) > 0), 5.0, hu)
    # Blur relative to air: the blur's zero padding must be air, not water.
    hu = gaussian_blur((hu + 1000.0).astype(np.float32), (0.6, 0.6, 0.6)) - 1000.0
    hu = (hu + rng.normal(0, CT_NOISE_HU, hu.shape)).astype(np.float32)
    ct = Grid(hu, scaled_affine(ct_sp, ct_origin), "ct", "HU",
              background=DEFAULT_BACKGROUND["ct"], empty_below=DEFAULT_EMPTY_BELOW["ct"])
    (x, y, z), pet_origin, pet_sp = axes(pet_spacing_mm)
    d = tissue_depth(x, y, z)
    suv = np.where(d < 0, 0.0, np.where(d < SKULL_MM[0], 0.8, 0.0))
    brain = d >= SKULL_MM[1]
    suv = np.where(brain, np.where(d < SKULL_MM[1] + 6.0, 8.0, 3.0), suv)
    suv = np.where(brain & (ventricles(x, y, z) > 0), 0.3, suv)
    suv = gaussian_blur(suv.astype(np.float32), (PET_FWHM_MM / 2.3548) / pet_sp)
    suv = np.clip(suv + rng.normal(0, 0.2, suv.shape) * np.sqrt(np.maximum(suv, 0) / 8.0), 0, None)
    pet = Grid(suv.astype(np.float32), scaled_affine(pet_sp, pet_origin), "pet", "SUVbw",
               background=DEFAULT_BACKGROUND["pet"], empty_below=DEFAULT_EMPTY_BELOW["pet"])
    return ct, pet


# ---------------------------------------------------------------- the LH phantom with known truth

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
        v = shift_sum(v, g, axis)
    if noise:
        v += np.random.default_rng(seed).normal(0, noise, v.shape).astype(np.float32)
    inner = np.abs(r - r_core) < np.abs(r - r_shell)
    truth = np.where(inner[..., None], np.float32([100.0, 200.0]), np.float32([0.0, 100.0]))
    dist = np.minimum(np.abs(r - r_core), np.abs(r - r_shell))
    return Grid(v, scaled_affine(spacing_mm), "ct", "HU"), truth, dist


# ---------------------------------------------------------------- a whole-body torso at any size

TORSO_HU = {"air": -1000.0, "fat": -100.0, "soft": 40.0, "lung": -850.0, "liver": 60.0,
            "kidney": 30.0, "aorta": 45.0, "bone": 700.0, "marrow": 250.0}
TORSO_SUV = {"air": 0.0, "fat": 0.3, "soft": 0.8, "lung": 0.4, "liver": 2.2, "kidney": 3.5,
             "aorta": 1.6, "bone": 0.6, "marrow": 1.2, "lesion": 9.0}
TORSO_FOV_MM = 500.0   # scanners' usual display field of view


def _ellipse(x, y, cx, cy, ax, ay):
    return ((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2 <= 1.0


def torso_labels(shape=(512, 512, 300), spacing_mm=(0.977, 0.977, 2.0)) -> tuple[np.ndarray, list]:
    """(label volume uint8, names): a torso from pelvis (k = 0) to shoulders: body of fat
    and soft tissue, lungs in the upper 45%, liver and kidneys in the middle, aorta and a
    spine of cortical bone around marrow along the whole length, and three lesions. Built
    slab by slab (2D ellipses per slice), so any size costs one uint8 volume."""
    names = ["air", "fat", "soft", "lung", "liver", "kidney", "aorta", "bone", "marrow", "lesion"]
    code = {n: i for i, n in enumerate(names)}
    nx, ny, nz = shape
    sx, sy, sz = spacing_mm
    x = ((np.arange(nx) - (nx - 1) / 2) * sx)[:, None]
    y = ((np.arange(ny) - (ny - 1) / 2) * sy)[None, :]
    labels = np.zeros(shape, np.uint8)
    length_mm = nz * sz
    lesions = [(60.0, -20.0, 0.75, 12.0), (-70.0, 10.0, 0.55, 18.0), (30.0, 40.0, 0.3, 10.0)]
    for k in range(nz):
        t = k / max(nz - 1, 1)            # 0 pelvis .. 1 shoulders
        z_mm = k * sz
        width = 170.0 + 20.0 * np.sin(np.pi * t)
        sl = np.zeros((nx, ny), np.uint8)
        sl[_ellipse(x, y, 0, 0, width, 115.0)] = code["fat"]
        sl[_ellipse(x, y, 0, 5.0, width - 15.0, 100.0)] = code["soft"]
        if t > 0.55:                      # thorax
            for side in (-1, 1):
                sl[_ellipse(x, y, side * 80.0, -5.0, 60.0, 75.0 * min(1.0, (t - 0.55) / 0.1))] = code["lung"]
        if 0.35 < t < 0.62:               # liver (patient's right = -x in this layout), kidneys
            sl[_ellipse(x, y, -60.0, -10.0, 85.0, 70.0)] = code["liver"]
        if 0.3 < t < 0.45:
            for side in (-1, 1):
                sl[_ellipse(x, y, side * 70.0, 55.0, 28.0, 35.0)] = code["kidney"]
        sl[_ellipse(x, y, -25.0, 35.0, 12.0, 12.0)] = code["aorta"]
        sl[_ellipse(x, y, 0.0, 70.0, 22.0, 18.0)] = code["bone"]
        sl[_ellipse(x, y, 0.0, 70.0, 17.0, 13.0)] = code["marrow"]
        for lx, ly, lt, r in lesions:
            dz = z_mm - lt * length_mm
            if abs(dz) < r:
                sl[_ellipse(x, y, lx, ly, np.sqrt(r * r - dz * dz), np.sqrt(r * r - dz * dz))] = code["lesion"]
        labels[:, :, k] = sl
    return labels, names


def torso_phantom(shape=(512, 512, 300), spacing_mm=None, noise_hu: float = 15.0, seed: int = 0) -> Grid:
    """A whole-body-like CT in HU of the given shape (torso_labels), with Gaussian noise of
    sd noise_hu everywhere (air too, as in a real CT). Default spacing: a 500 mm field of
    view in-plane and 2 mm slices (the usual whole-body CT of a PET/CT)."""
    if spacing_mm is None:
        spacing_mm = (TORSO_FOV_MM / shape[0], TORSO_FOV_MM / shape[1], 2.0)
    labels, names = torso_labels(shape, spacing_mm)
    hu = np.array([TORSO_HU.get(n, TORSO_HU["soft"]) for n in names], np.float32)
    values = hu[labels]
    del labels
    rng = np.random.default_rng(seed)
    for k in range(values.shape[2]):      # slab by slab: no float64 volume of noise
        values[:, :, k] += rng.standard_normal(values.shape[:2], dtype=np.float32) * np.float32(noise_hu)
    return Grid(values, scaled_affine(spacing_mm), "ct", "HU")


def torso_pet(ct_shape=(512, 512, 300), ct_spacing_mm=None, pet_spacing_mm=(4.0, 4.0, 4.0),
              noise_fraction: float = PET_NOISE_FRACTION, seed: int = 0) -> Grid:
    """The PET (SUVbw) of torso_phantom's body on its own coarser grid over the same field
    of view (first voxel centres aligned at the CT's first corner), with Poisson-like noise
    (sd proportional to the square root of the uptake)."""
    if ct_spacing_mm is None:
        ct_spacing_mm = (TORSO_FOV_MM / ct_shape[0], TORSO_FOV_MM / ct_shape[1], 2.0)
    extent_mm = np.asarray(ct_shape) * np.asarray(ct_spacing_mm, float)
    shape = tuple(max(1, int(round(e / s))) for e, s in zip(extent_mm, pet_spacing_mm))
    spacing = extent_mm / np.asarray(shape)
    labels, names = torso_labels(shape, spacing)
    suv = np.array([TORSO_SUV[n] for n in names], np.float32)[labels]
    rng = np.random.default_rng(seed)
    suv += (rng.standard_normal(suv.shape, dtype=np.float32) * noise_fraction
            * np.sqrt(np.maximum(suv, 0.0) * TORSO_SUV["soft"]))
    np.maximum(suv, 0.0, out=suv)
    # Same first corner as the CT: voxel centres half a voxel in from it.
    origin = (spacing - np.asarray(ct_spacing_mm, float)) / 2
    return Grid(suv, scaled_affine(spacing, origin), "pet", "SUVbw")
