"""One record per renderer: the CLI choices, the operators' menus, batch outputs, dispatch and
the support probe all read this table (the Blender side is addon/host/engines.py).

`blender`: rendered by Blender's own engine through the study's material (Cycles, EEVEE);
`needs_volume_grids`: the build must render VDB volume grids (Debian's Cycles, built without
NanoVDB, renders them black); `pixels_by_filter`: an area pixel (`--pixels area`) comes from
the engine's own pixel filter rather than from averaging sub-pixel centres; `projections`: how
it can turn a ray into a pixel (transfer.PROJECTIONS; Cycles and EEVEE integrate light along
the ray and cannot take a maximum over it).
"""
from __future__ import annotations

from dataclasses import dataclass

from .transfer import PROJECTIONS


@dataclass(frozen=True)
class Engine:
    name: str
    label: str
    description: str
    blender: bool = False
    needs_volume_grids: bool = False
    pixels_by_filter: bool = False
    projections: tuple = ("composite",)


CYCLES = Engine("cycles", "Cycles", "Blender's path tracer, through the study's material",
                blender=True, needs_volume_grids=True, pixels_by_filter=True)
EEVEE = Engine("eevee", "EEVEE", "Blender's real-time engine, volume settings from the data", blender=True)
PREVIEW = Engine("preview", "Preview", "The GPU slicing preview the viewport draws (fast)",
                 projections=tuple(PROJECTIONS))
REFERENCE = Engine("reference", "Reference", "The numpy ray marcher the others are measured against (slow)",
                   projections=tuple(PROJECTIONS))

ENGINES = (CYCLES, EEVEE, PREVIEW, REFERENCE)
BY_NAME = {e.name: e for e in ENGINES}
NAMES = tuple(BY_NAME)
# Cycles where this build renders volume grids, else EEVEE (addon/engines.resolve).
AUTO = "auto"
AUTO_ORDER = ("cycles", "eevee")


def drawing(projection: str) -> tuple[str, ...]:
    """The engines that draw a projection, in table order."""
    return tuple(e.name for e in ENGINES if projection in e.projections)


def require_projection(name: str, projection: str):
    """Refuse, in one line naming the engines that can, a projection the engine cannot draw
    (never a composite image in its place)."""
    if projection not in PROJECTIONS:
        from .errors import InputError
        raise InputError(f"unknown projection {projection!r}; choose one of {', '.join(PROJECTIONS)}")
    if projection not in get(name).projections:
        from .errors import InputError
        raise InputError(f"the {projection} projection is drawn by --engine {' or '.join(drawing(projection))} "
                         f"only: {get(name).label} composites along the ray")


def choices(auto: bool = True, only=None) -> tuple[str, ...]:
    """Engine names a command accepts (`only`: a subset, in table order), "auto" first."""
    names = tuple(n for n in NAMES if only is None or n in only)
    return ((AUTO,) if auto else ()) + names


def get(name: str) -> Engine:
    """The record of an engine name (not "auto": resolve it first)."""
    try:
        return BY_NAME[name]
    except KeyError:
        from .errors import InputError
        raise InputError(f"unknown engine {name!r}; choose one of {', '.join(choices())}") from None


def enum_items(auto: bool = True, only=None) -> list[tuple[str, str, str]]:
    """Blender EnumProperty items: "auto" and the engines, with their descriptions."""
    items = [(AUTO, "Automatic", "Cycles where this Blender renders volume grids, else EEVEE")] if auto else []
    return items + [(e.name, e.label, e.description) for e in ENGINES if only is None or e.name in only]
