"""Open a CT or PET volume from a path, whatever its format: DICOM folder or file,
NIfTI (.nii, .nii.gz), NRRD (.nrrd, or .nhdr with detached data), TIFF stack (a folder of
.tif files or one multi-page file, with the spacing the user gives)."""
from __future__ import annotations

import os

from . import dicom_read, limits, volume_files
from .errors import InputError
from .grid import Grid, slab_single_slices

from .modality import BY_KEY, key_of_code


def list_series(path: str, walk: limits.WalkLimits | None = None) -> dict:
    """What a folder holds: image series (modality, series number, slices, size, hash), the
    segmentation objects, the files skipped (non-image objects, non-DICOM files) and how far
    the search went, for the user to choose from."""
    if not os.path.exists(path):
        raise InputError(f"path does not exist: {limits.printable(path)}")
    scan = dicom_read.scan_folder(path, walk)
    return {"series": [{"id": s.uid_hash, "modality": key_of_code(s.modality), "number": s.number,
                        "slices": len(s.paths), "size": [s.columns, s.rows]} for s in scan.series],
            "segmentations": [{"kind": kind, "file": limits.printable(os.path.relpath(f, path)),
                               "references": ref} for f, kind, ref in scan.segmentations],
            "skipped": scan.skipped, "summary": scan.summary(), "stopped": scan.stopped}


# Formats people drop or pick by mistake, by their first bytes: (magic, offset, what it is).
OTHER_FORMATS = ((b"\x89PNG", 0, "a PNG image"), (b"\xff\xd8\xff", 0, "a JPEG image"), (b"GIF8", 0, "a GIF image"),
                 (b"BM", 0, "a BMP image"), (b"%PDF", 0, "a PDF document"), (b"PK\x03\x04", 0, "a ZIP archive"),
                 (b"\x1f\x8b", 0, "a gzip file"), (b"BLENDER", 0, "a Blender file"), (b"RIFF", 0, "a RIFF file"))
VOLUME_FORMATS = "a DICOM, NIfTI, NRRD or TIFF volume"


def _refuse_other_formats(path: str):
    """One line naming what a file is when it is plainly not a volume (an image, a document,
    an archive), rather than "no DICOM image series in it"."""
    try:
        with open(path, "rb") as f:
            head = f.read(132)
    except OSError:
        return
    if head[128:132] == b"DICM":
        return
    name = limits.printable(os.path.basename(path))
    for magic, offset, what in OTHER_FORMATS:
        if head[offset:offset + len(magic)] == magic:
            raise InputError(f"{name} is {what}, not {VOLUME_FORMATS}")
    if not head:
        raise InputError(f"{name} is empty, not {VOLUME_FORMATS}")


def _choose(series, code: str, wanted: str | None, label: str):
    if wanted is None:
        return dicom_read.pick_series(series, code)
    matches = [s for s in series if s.uid_hash.startswith(wanted)]
    if len(matches) != 1:
        listing = ", ".join(s.summary() for s in series)
        raise InputError(f"{label}: series id {wanted!r} matches {len(matches)} series (found: {listing})")
    return matches[0]


def load_volume(path: str, modality: str, series_id: str | None = None,
                progress=None, spacing_mm=None) -> tuple[Grid, list[str]]:
    """The grid of one modality ('ct' or 'pet') at path and notes for the user (see
    load_volume_steps); progress(fraction) is told as slices arrive."""
    return dicom_read.drive(load_volume_steps(path, modality, series_id, spacing_mm), progress)


def load_volume_steps(path: str, modality: str, series_id: str | None = None, spacing_mm=None,
                      allow_outside_data: bool = False, scan=None):
    """See _load_steps; a single slice becomes a slab one voxel thick (grid.slab_single_slices).
    `scan`: the folder's dicom_read.FolderScan when the caller has searched it already."""
    grid, notes = yield from _load_steps(path, modality, series_id, spacing_mm, allow_outside_data, scan)
    grid, changed = slab_single_slices(grid)
    if changed:
        notes.append(f"{modality.upper()}: one voxel thick: shown as a slab of that thickness")
    return grid, notes


def _load_steps(path: str, modality: str, series_id: str | None = None, spacing_mm=None,
                allow_outside_data: bool = False, scan=None):
    """The grid of one modality ('ct' or 'pet') found at path, and notes for the user.

    series_id (a prefix of the id that list_series shows) picks one DICOM series; without
    it the series of that modality with the most slices is taken. A generator: yields
    fractions done, returns (grid, notes); stop iterating to cancel."""
    if not os.path.exists(path):
        raise InputError(f"{modality.upper()} path does not exist: {limits.printable(path)}")
    lower = path.lower()
    if lower.endswith((".nii", ".nii.gz")):
        return volume_files.load_nifti(path, modality)
    if lower.endswith((".nrrd", ".nhdr")):
        return volume_files.load_nrrd(path, modality, allow_outside_data)
    if volume_files.is_tiff_source(path):
        return volume_files.load_tiff_stack(path, modality, spacing_mm)
    code = BY_KEY[modality].code   # DICOM series name their modality by DICOM's code
    if os.path.isfile(path):
        _refuse_other_formats(path)
    scan = scan if scan is not None else dicom_read.scan_folder(path)
    scan.require_complete()
    series, skipped = dicom_read.require_series(scan), scan.skipped
    chosen = _choose(series, code, series_id, modality.upper())
    notes = [f"{modality.upper()}: {chosen.summary()}"]
    if series_id is None and len([s for s in series if s.modality == code]) > 1:
        notes.append(f"{modality.upper()}: several {code} series; chose the one with most slices")
    if skipped:
        notes.append(f"{modality.upper()}: skipped {len(skipped)} file(s), e.g. {skipped[0]}")
    try:
        grid, series_notes = yield from dicom_read.load_series_steps(chosen)
    except (AttributeError, TypeError, ValueError, KeyError, IndexError, OverflowError) as e:
        if isinstance(e, InputError):
            raise
        # A header malformed in a way no check above foresaw: still the user's to fix.
        raise InputError(f"{modality.upper()}: malformed DICOM header ({type(e).__name__}: {e})") from None
    notes += [f"{modality.upper()}: {n}" for n in series_notes]
    if "suv_rule" in grid.metadata:
        notes.append(f"PET units: {grid.units} ({grid.metadata['suv_rule']})")
    return grid, notes
