"""Default looks: what a study shows right after import, before the user tunes it."""
from __future__ import annotations

from .modality import MR
from .transfer import FusionParams, ModalityStyle, SpikeTF


def default_params() -> FusionParams:
    """CT: dense tissue and bone faint and grey; PET: uptake above ~1.5 SUV glowing hot.

    The CT spike rises from soft tissue (50 HU) to dense bone/glass (300 HU) so that
    water and fat stay clear; the PET spike starts above typical background (1.5 SUV).
    Fusion 70/30 PET/CT, as the paper's figure 3.
    """
    ct = ModalityStyle(SpikeTF(centre=300.0, left_width=250.0, right_width=700.0,
                               alpha_min=0.0, alpha_max=0.12), "grayscale", -200.0, 1200.0)
    pet = ModalityStyle(SpikeTF(centre=4.0, left_width=2.5, right_width=6.0,
                                alpha_min=0.0, alpha_max=0.35), "hot", 0.0, 5.0)
    return FusionParams({"ct": ct, "pet": pet}, ratio=0.7, unit_distance_mm=1.0)


MR_WEIGHT = 0.3   # an imported MR's share of the fusion (transfer.fusion_shares)
MR_SAMPLE_STRIDE = 7   # every 7th voxel is plenty for percentiles, and 7x cheaper


def mr_style(grid) -> ModalityStyle:
    """MR signal has no absolute scale (it differs by scanner, sequence and any
    normalisation): the window spans the 1st to 99.5th percentile of the signal and the
    spike rises over the brightest tenth (fat in T1, fluid in T2), faintly."""
    import numpy as np
    values = grid.values.ravel()[::MR_SAMPLE_STRIDE]
    values = values[np.isfinite(values) & (values >= grid.empty_below)]
    if not values.size:
        return ModalityStyle(SpikeTF(1.0, 1.0, 1.0, 0.0, 0.08), "grayscale", 0.0, 1.0)
    lo, mid, high, top = (float(v) for v in np.percentile(values, [1.0, 50.0, 90.0, 99.5]))
    spread = max(top - lo, 1e-6)
    return ModalityStyle(SpikeTF(high, max(high - mid, 0.05 * spread), max(top - high, 0.05 * spread), 0.0, 0.08),
                         "grayscale", lo, top)


def study_params(grids) -> FusionParams:
    """The defaults for a new study of these grids: default_params, with an MR's style
    from its own signal and MR_WEIGHT when there is one."""
    params = default_params()
    mr = next((g for g in grids if g.modality == MR.key), None)
    if mr is not None:
        params.styles[MR.key], params.mr_weight = mr_style(mr), MR_WEIGHT
    return params


# Spikes a radiologist recognises, placed after 3D Slicer's volume-rendering presets
# (presets.xml): the HU ranges where Slicer's opacity rises and falls; opacity is per
# millimetre here (SPEC 4), chosen so that a few centimetres stay translucent.
CT_PRESETS: dict[str, ModalityStyle] = {
    # CT-Bone: opacity from -16 HU to its top at 641 HU, flat above.
    "ct_bone": ModalityStyle(SpikeTF(641.0, 657.0, 2430.0, 0.0, 0.5), "grayscale", -200.0, 1500.0),
    # CT-Soft-Tissue: -167 to 240 HU.
    "ct_soft_tissue": ModalityStyle(SpikeTF(40.0, 207.0, 200.0, 0.0, 0.04), "grayscale", -160.0, 240.0),
    # CT-Lung: the parenchyma box -599 to -400 HU.
    "ct_lung": ModalityStyle(SpikeTF(-500.0, 100.0, 100.0, 0.0, 0.15), "grayscale", -1000.0, -300.0),
    # CT-Fat: the box -99 to -60 HU.
    "ct_fat": ModalityStyle(SpikeTF(-80.0, 20.0, 20.0, 0.0, 0.15), "grayscale", -150.0, 0.0),
    # CT-Chest-Vessels: rises from -1278 HU to 23 HU, falls by 439 HU (the paper's lung vessels).
    "ct_vessels": ModalityStyle(SpikeTF(23.0, 1300.0, 417.0, 0.0, 0.1), "grayscale", -1000.0, 400.0),
}
PET_PRESETS: dict[str, ModalityStyle] = {
    # Uptake above typical background (~1.5 SUV), peaking at 4 SUV.
    "pet_uptake": ModalityStyle(SpikeTF(4.0, 2.5, 6.0, 0.0, 0.35), "hot", 0.0, 5.0),
    # Hot spots only: lesions above 5 SUV.
    "pet_hot_spots": ModalityStyle(SpikeTF(10.0, 5.0, 10.0, 0.0, 0.5), "pet_heat", 0.0, 15.0),
    # Whole-body overview, faint: everything above blood pool.
    "pet_overview": ModalityStyle(SpikeTF(2.5, 1.5, 10.0, 0.0, 0.05), "pet_heat", 0.0, 10.0),
}


# MR: none shipped (its signal has no absolute scale); users save their own per protocol.
MR_PRESETS: dict[str, ModalityStyle] = {}
SHIPPED = {"ct": CT_PRESETS, "pet": PET_PRESETS, "mr": MR_PRESETS}   # modality key -> presets


def preset(name: str) -> tuple[str, ModalityStyle]:
    """(modality key, a copy of the preset's style)."""
    import copy
    for key, shipped in SHIPPED.items():
        if name in shipped:
            return key, copy.deepcopy(shipped[name])
    raise KeyError(f"no preset named {name!r}; known: {', '.join(n for s in SHIPPED.values() for n in s)}")
