"""One record per image modality: every enum, CLI choice, grid name and default reads it.

`key` is the grid name in the study's VDB and the word users type (`--modality ct`); `code`
is DICOM's Modality; `units` what the values are after import; `empty_below` the value
below which a voxel is empty space (opacity 0 in every renderer, inactive in the sparse VDB)
and `background` the value of inactive voxels and of everything outside the grid.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Modality:
    key: str
    code: str
    label: str
    units: str
    empty_below: float
    background: float


# CT: air is -1000 HU with noise of a few tens of HU; -975 lies below every tissue, lung
# parenchyma included (emphysema starts at -950). PET: SUVbw below 0.05 is far below blood
# pool (~1.5) and any clinical threshold. MR: signal in arbitrary units that differ by
# scanner and sequence; only no signal at all (0, the padding of a cropped or masked image)
# is empty. SEG: a segmentation's labels or fractions
# (core/segments.py), 0 outside; not an image the transfer functions shade.
CT = Modality("ct", "CT", "CT", "HU", -975.0, -1000.0)
PET = Modality("pet", "PT", "PET", "SUVbw", 0.05, 0.0)
MR = Modality("mr", "MR", "MR", "a.u.", 1e-6, 0.0)
SEG = Modality("seg", "SEG", "Segmentation", "label", 1e-6, 0.0)

IMAGES = (CT, PET, MR)                   # what the study shades and the commands take
BY_KEY = {m.key: m for m in (*IMAGES, SEG)}
BY_CODE = {m.code: m for m in (*IMAGES, SEG)}
KEYS = tuple(m.key for m in IMAGES)      # CLI choices: ("ct", "pet", "mr")


def key_of_code(code: str) -> str:
    """DICOM's Modality -> the project's key: the only place the two vocabularies meet (DICOM
    reading and writing call it). A modality without a record keeps its code, lower case."""
    record = BY_CODE.get(code)
    return record.key if record is not None else code.lower()


def stored_key(word: str) -> str:
    """The modality a study file stores: a key, or a DICOM code in files written before the
    grids carried keys."""
    return word if word in BY_KEY else key_of_code(word)


def enum_items() -> list[tuple[str, str, str]]:
    """Blender EnumProperty items of the image modalities."""
    return [(m.key, m.label, f"The study's {m.label} grid ({m.key})") for m in IMAGES]
