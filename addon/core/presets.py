"""Default looks: what a study shows right after import, before the user tunes it."""
from __future__ import annotations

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
    return FusionParams(ct, pet, ratio=0.7, unit_distance_mm=1.0)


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


def preset(name: str) -> tuple[str, ModalityStyle]:
    """('ct' or 'pet', a copy of the preset's style)."""
    import copy
    if name in CT_PRESETS:
        return "ct", copy.deepcopy(CT_PRESETS[name])
    if name in PET_PRESETS:
        return "pet", copy.deepcopy(PET_PRESETS[name])
    raise KeyError(f"no preset named {name!r}; known: {', '.join([*CT_PRESETS, *PET_PRESETS])}")
