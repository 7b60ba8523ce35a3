"""Transfer math of SPEC.md sections 2-5: alpha spike, lookup tables, extinction, fusion.

Every renderer (reference, preview, node groups) implements exactly these formulas;
this module is the executable form of the contract and the reference uses it directly.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict

import math

import numpy as np

ALPHA_CLAMP = 1.0 - 1e-6  # SPEC 4: opaque TFs give a large, finite extinction
WIDTH_EPS = 1e-6          # node groups divide by max(width, WIDTH_EPS); see spike_alpha
MAX_LH_REGIONS = 8        # region slots of the LH Region node group and the preview shader


@dataclass
class SpikeTF:
    """SPEC 2 alpha spike, in the modality's units (HU for CT, SUVbw for PET)."""
    centre: float
    left_width: float
    right_width: float
    alpha_min: float = 0.0
    alpha_max: float = 1.0

    def warnings(self) -> list[str]:
        out = []
        if self.left_width < 0 or self.right_width < 0:
            out.append("spike widths must be >= 0; negative widths are treated as 0")
        if self.left_width <= 0 and self.right_width <= 0:
            out.append("both spike widths are 0: a single value is selected, "
                       "which no sampled renderer can show")
        return out


@dataclass
class LHRegionTF:
    """One rectangle of the 2D transfer function over (FL, FH), the LH classification."""
    fl_lo: float
    fl_hi: float
    fh_lo: float
    fh_hi: float
    colour: tuple = (1.0, 1.0, 1.0)   # linear RGB
    opacity: float = 0.3              # per unit distance, as the spike's alpha


@dataclass
class ModalityStyle:
    """How one modality looks: its spike, lookup table and colour window. With LH regions
    (and the modality's FL/FH grids) the regions give its opacity and colour instead."""
    spike: SpikeTF
    lut: str = "grayscale"
    window_lo: float = 0.0
    window_hi: float = 1.0
    regions: tuple = ()               # of LHRegionTF, at most MAX_LH_REGIONS


# How a ray becomes a pixel (SPEC 6 and the projections section): emission-absorption, or the
# maximum / minimum / mean of each modality's samples along the ray through its window and LUT.
PROJECTIONS = {
    "composite": ("Composite", "Emission-absorption through the transfer functions (the default)"),
    "mip": ("MIP", "Maximum intensity projection: each modality's largest value along the ray"),
    "minip": ("MinIP", "Minimum intensity projection: each modality's smallest value (airways)"),
    "mean": ("Mean", "Average intensity projection: each modality's mean value along the ray"),
}


@dataclass
class FusionParams:
    """Everything SPEC 2-6 needs besides the grids themselves: each modality's style by its
    key (core/modality.py), PET's weight r and an MR's share m (fusion_shares; at m = 0, or
    with no MR style, it is SPEC 5 exactly) and the opacity unit distance."""
    styles: dict[str, ModalityStyle]
    ratio: float = 0.5              # PET weight r (SPEC 5)
    unit_distance_mm: float = 1.0   # opacity unit distance d0 (SPEC 4)
    mr_weight: float = 0.0          # MR share m of the fusion, in [0, 1]
    projection: str = "composite"   # a key of PROJECTIONS

    def shares(self) -> dict[str, float]:
        return fusion_shares(self.ratio, self.mr_weight if "mr" in self.styles else 0.0)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FusionParams":
        def style(s):
            regions = tuple(LHRegionTF(**r) for r in s.get("regions", ()))
            return ModalityStyle(SpikeTF(**s["spike"]), s["lut"], s["window_lo"], s["window_hi"], regions)
        styles = {key: style(s) for key, s in d["styles"].items()}
        return cls(styles, d["ratio"], d["unit_distance_mm"], d.get("mr_weight", 0.0),
                   d.get("projection", "composite"))


def check_params(params: "FusionParams", where: str = "the study"):
    """InputError naming the first value that would make a picture of non-numbers: a
    non-finite or out-of-range share, unit distance, spike or window, an unknown LUT (a .blend's
    contents are input too)."""
    from .errors import InputError

    def finite(value, name):
        if not math.isfinite(float(value)):
            raise InputError(f"{where}'s {name} is {value}: set it to a number (in the panel or with `look`)")
    for name, value, lo in (("fusion ratio", params.ratio, 0.0), ("MR weight", params.mr_weight, 0.0)):
        finite(value, name)
        if not lo <= value <= 1.0:
            raise InputError(f"{where}'s {name} is {value:g}: it must be between 0 and 1")
    finite(params.unit_distance_mm, "unit distance")
    if params.unit_distance_mm <= 0:
        raise InputError(f"{where}'s unit distance is {params.unit_distance_mm:g} mm: it must be above 0")
    for key, style in params.styles.items():
        s = style.spike
        for name, value in (("spike centre", s.centre), ("left width", s.left_width), ("right width", s.right_width),
                            ("minimum opacity", s.alpha_min), ("maximum opacity", s.alpha_max),
                            ("window low", style.window_lo), ("window high", style.window_hi)):
            finite(value, f"{key.upper()} {name}")
        if style.lut not in LUTS:
            raise InputError(f"{where}'s {key.upper()} lookup table {style.lut!r} is unknown; choose one of "
                             f"{', '.join(LUTS)}")


def _srgb_to_linear(c: float) -> float:
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def _display_table(points_255):
    """A table given as display (sRGB) colours at positions 0..255, as 3D Slicer lists its
    colour nodes, made linear so that the Standard view shows Slicer's colours."""
    return tuple((pos / 255.0, tuple(round(_srgb_to_linear(c), 6) for c in rgb)) for pos, rgb in points_255)


# Lookup tables as control points (position in [0, 1], linear RGB), piecewise linear.
LUTS: dict[str, tuple[tuple[float, tuple[float, float, float]], ...]] = {
    "grayscale": ((0.0, (0.0, 0.0, 0.0)), (1.0, (1.0, 1.0, 1.0))),
    "inverse_grayscale": ((0.0, (1.0, 1.0, 1.0)), (1.0, (0.0, 0.0, 0.0))),  # Slicer's PET-MIP
    # "hot": black -> red -> yellow -> white, at the breakpoints of the classic hot map.
    "hot": ((0.0, (0.0, 0.0, 0.0)), (0.375, (1.0, 0.0, 0.0)),
            (0.75, (1.0, 1.0, 0.0)), (1.0, (1.0, 1.0, 1.0))),
    # 3D Slicer's PET colour tables (vtkMRMLPETProceduralColorNode).
    "pet_heat": _display_table(((0, (0, 0, 0)), (35, (0.36, 0, 0)), (38, (0.5, 0, 0)), (50, (0.7, 0.1, 0)),
                                (70, (0.7, 0.5, 0)), (87, (1, 1, 0)), (255, (1, 1, 1)))),
    "pet_rainbow": _display_table(((0, (0, 0, 0)), (35, (0, 0, 0.3)), (38, (0.2, 0, 0.3)), (50, (0.5, 0, 0)),
                                   (70, (0.7, 0.5, 0)), (87, (1, 1, 0)), (255, (1, 1, 1)))),
    "pet_dicom": _display_table(((0, (0, 0, 0)), (63, (0, 0.501961, 0.490196)), (128, (0.501961, 0, 1)),
                                 (192, (1, 0.501961, 0)), (255, (1, 1, 1)))),
    "hot_metal_blue": _display_table(((0, (0, 0, 0)), (85, (0, 0, 0.654902)), (102, (0.196078, 0, 0.784314)),
                                      (119, (0.352941, 0, 0.588235)), (136, (0.549020, 0.125490, 0.196078)),
                                      (153, (0.745098, 0.250980, 0)), (170, (1, 0.376471, 0)),
                                      (255, (1, 1, 1)))),
}


def spike_alpha(x, tf: SpikeTF) -> np.ndarray:
    """alpha(x) of SPEC 2. Non-finite x gives 0 (it counts as outside every grid)."""
    x = np.asarray(x, dtype=np.float64)
    c = float(tf.centre)
    wl = max(float(tf.left_width), 0.0)
    wr = max(float(tf.right_width), 0.0)
    d = x - c
    with np.errstate(invalid="ignore", divide="ignore"):
        # Zero width: the edge is a step at c (the limit wl -> 0+), s(c) = 1.
        left = np.where(d >= 0, 1.0, 0.0) if wl == 0 else np.clip(1.0 + d / wl, 0.0, 1.0)
        right = np.where(d <= 0, 1.0, 0.0) if wr == 0 else np.clip(1.0 - d / wr, 0.0, 1.0)
    s = np.minimum(left, right)
    a_min = float(np.clip(tf.alpha_min, 0.0, 1.0))
    a_max = float(np.clip(tf.alpha_max, 0.0, 1.0))
    alpha = a_min + (a_max - a_min) * s
    return np.where(np.isfinite(x), alpha, 0.0)


def lut_colour(x, lut: str, lo: float, hi: float) -> np.ndarray:
    """L(x) of SPEC 3: linear RGB, piecewise linear, clamped at the window ends."""
    points = LUTS[lut]
    x = np.asarray(x, dtype=np.float64)
    span = hi - lo
    u = (x - lo) / span if span != 0 else np.where(x >= lo, 1.0, 0.0)
    u = np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0)
    pos = np.array([p for p, _ in points])
    rgb = np.array([c for _, c in points])
    return np.stack([np.interp(u, pos, rgb[:, ch]) for ch in range(3)], axis=-1)


def extinction_per_m(alpha, unit_distance_mm: float) -> np.ndarray:
    """sigma of SPEC 4, per metre (Blender units), from the opacity of a d0 slab."""
    a = np.clip(np.asarray(alpha, dtype=np.float64), 0.0, ALPHA_CLAMP)
    return -np.log1p(-a) / (unit_distance_mm * 1e-3)


def fusion_shares(ratio: float, mr_weight: float = 0.0) -> dict[str, float]:
    """Each modality's share of the fusion: SPEC 5's (1 - r, r) for CT and PET, scaled by
    1 - m when an MR takes share m. The shares sum to 1, so alpha_f <= 1 still holds."""
    r = float(np.clip(ratio, 0.0, 1.0))
    m = float(np.clip(mr_weight, 0.0, 1.0))
    return {"ct": (1.0 - m) * (1.0 - r), "pet": (1.0 - m) * r, "mr": m}


def fuse_shares(samples: dict, shares: dict):
    """SPEC 5 over any modalities: samples maps a key to (alpha, colour), shares a key to
    its share; w = share * alpha, alpha_f = sum(w), C_f = sum(w * colour) / alpha_f (0
    where alpha_f = 0). Returns (alpha_f, C_f)."""
    alpha_f = premult = None
    for key, (alpha, rgb) in samples.items():
        w = shares.get(key, 0.0) * np.asarray(alpha, dtype=np.float64)
        alpha_f = w if alpha_f is None else alpha_f + w
        c = w[..., None] * np.asarray(rgb)
        premult = c if premult is None else premult + c
    safe = np.where(alpha_f > 0, alpha_f, 1.0)
    colour = np.where(alpha_f[..., None] > 0, premult / safe[..., None], 0.0)
    return alpha_f, colour


def region_alpha_colour(fl, fh, regions):
    """Opacity and colour of the 2D (FL, FH) transfer function. A sample belongs to each
    rectangle that contains it (edges included); its opacity is the largest opacity of
    those, its colour their opacity-weighted mean. Outside all, and for non-finite FL or FH,
    the opacity is 0. Only the first MAX_LH_REGIONS regions count (the GPU has that many)."""
    fl = np.asarray(fl, dtype=np.float64)
    fh = np.asarray(fh, dtype=np.float64)
    alpha = np.zeros(fl.shape)
    weight = np.zeros(fl.shape)
    premult = np.zeros(fl.shape + (3,))
    with np.errstate(invalid="ignore"):
        for r in tuple(regions)[:MAX_LH_REGIONS]:
            inside = (fl >= r.fl_lo) & (fl <= r.fl_hi) & (fh >= r.fh_lo) & (fh <= r.fh_hi)
            w = np.where(inside, float(np.clip(r.opacity, 0.0, 1.0)), 0.0)
            alpha = np.maximum(alpha, w)
            weight += w
            premult += w[..., None] * np.asarray(r.colour, float)
    colour = np.where(weight[..., None] > 0, premult / np.where(weight > 0, weight, 1.0)[..., None], 0.0)
    return alpha, colour
