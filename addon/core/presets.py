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
