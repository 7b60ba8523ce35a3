"""Open a CT or PET volume from a path, whatever its format (DICOM folder or file)."""
from __future__ import annotations

import os

from . import dicom_read
from .errors import InputError
from .grid import Grid

MODALITY_CODES = {"ct": "CT", "pet": "PT"}


def load_volume(path: str, modality: str) -> tuple[Grid, list[str]]:
    """The grid of one modality ('ct' or 'pet') found at path, and notes for the user."""
    if not os.path.exists(path):
        raise InputError(f"{modality.upper()} path does not exist: {path}")
    code = MODALITY_CODES[modality]
    series, skipped = dicom_read.scan_folder(path)
    chosen = dicom_read.pick_series(series, code)
    notes = [f"{modality.upper()}: {chosen.summary()}"]
    if len([s for s in series if s.modality == code]) > 1:
        notes.append(f"{modality.upper()}: several {code} series; chose the one with most slices")
    if skipped:
        notes.append(f"{modality.upper()}: skipped {len(skipped)} file(s), e.g. {skipped[0]}")
    grid = dicom_read.load_series(chosen)
    if "suv_rule" in grid.metadata:
        notes.append(f"PET units: {grid.units} ({grid.metadata['suv_rule']})")
    return grid, notes
