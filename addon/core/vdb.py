"""Grids to and from one OpenVDB file, each grid with its own transform (SPEC 1).

Uses the ``openvdb`` module that Blender bundles; the Blender layer makes it importable
(``bpy.utils.expose_bundled_modules()``) before calling in. Values below a grid's
``empty_below`` are stored as the inactive background, so air and zero uptake cost
nothing on disk or in memory, and every renderer treats them as empty space.
"""
from __future__ import annotations

import json

import numpy as np

from . import limits, safe_write
from .errors import InputError
from .grid import Grid, empty_volume
from .modality import stored_key

FORMAT_VERSION = 1
# VDB transforms are in millimetres (patient space as DICOM gives it); the Volume object
# scales by 0.001 to metres. Cycles mis-samples grids whose voxels are a few thousandths
# of a unit (Blender 4.5 renders such a grid almost empty), so the grid stays in mm.
VDB_UNITS_PER_M = 1000.0


def vdb_transform_mm(affine_m: np.ndarray, sample_offset_voxels: float = 0.0) -> np.ndarray:
    """Index -> object (mm) matrix written to the VDB, with the Blender sampling offset.

    Blender before 5.0 samples voxel i at index i + 0.5 (measured: tests/blender/test_blender_vdb.py);
    writing the transform shifted by -0.5 voxel puts every voxel back where the affine says.
    """
    shift = np.eye(4)
    shift[:3, 3] = sample_offset_voxels
    return np.diag([VDB_UNITS_PER_M] * 3 + [1.0]) @ affine_m @ shift


FILL_SLAB_VOXELS = 1 << 22   # values prepared at a time for copyFromArray, in one reused buffer


def fill(vgrid, grid: Grid):
    """The grid's values into the openvdb grid, slab by slab along i (the slowest axis, in
    whole leaf nodes of 8): non-finite and empty-space values become the grid's background,
    which copyFromArray leaves inactive where it is the VDB's background too. A slab buffer
    instead of a sanitized copy of the volume: the copy was fresh memory, which on some
    machines costs more than the rest of the write (512x512x1200: 23 s of 35, profiled)."""
    values = grid.values
    per = max(8, FILL_SLAB_VOXELS // max(values[0].size, 1) // 8 * 8)
    buffer = np.empty((min(per, values.shape[0]),) + values.shape[1:], np.float32)
    background = np.float32(grid.background)
    for i0 in range(0, values.shape[0], per):
        slab = buffer[:min(per, values.shape[0] - i0)]
        slab[...] = values[i0:i0 + len(slab)]
        empty = ~np.isfinite(slab)
        empty |= slab < grid.empty_below
        slab[empty] = background
        vgrid.copyFromArray(slab, ijk=(i0, 0, 0), tolerance=0.0)


def to_vdb_grid(grid: Grid, name: str | None = None, sample_offset_voxels: float = 0.0):
    import openvdb
    g = openvdb.FloatGrid(float(grid.background))
    fill(g, grid)
    g.prune(tolerance=0.0)  # leaves that hold only background collapse to inactive tiles
    g.name = name or grid.modality
    # openvdb takes row vectors (translation in the last row): the transpose of ours.
    g.transform = openvdb.createLinearTransform(
        vdb_transform_mm(grid.affine, sample_offset_voxels).T.tolist())
    g.gridClass = openvdb.GridClass.FOG_VOLUME if hasattr(openvdb, "GridClass") else g.gridClass
    meta = {
        "petct_modality": grid.modality,
        "petct_units": grid.units,
        "petct_shape": ",".join(str(n) for n in grid.shape),
        "petct_empty_below": float(grid.empty_below) if np.isfinite(grid.empty_below) else -3.0e38,
        "petct_affine": json.dumps(grid.affine.tolist()),
        "petct_format": FORMAT_VERSION,
        "petct_sample_offset": float(sample_offset_voxels),
    }
    for k, val in grid.metadata.items():
        if isinstance(val, (str, float, int, bool)) and not k.startswith("_"):   # "_": in memory only
            meta[f"petct_{k}"] = val
    for k, val in meta.items():
        g[k] = val
    return g


def write_vdb(path: str, grids: list[Grid], sample_offset_voxels: float = 0.0,
              names: list[str] | None = None) -> dict:
    """Write grids to one .vdb (temporary name, then rename). Returns active voxel counts.
    Grids are named after their modality (ct, pet) unless `names` says otherwise."""
    names = names or [None] * len(grids)
    vgrids = [to_vdb_grid(g, n, sample_offset_voxels=sample_offset_voxels) for g, n in zip(grids, names)]
    return _write_atomic(path, vgrids)


def _write_atomic(path, vgrids: list) -> dict:
    """openvdb.write raises nothing on a full disk: the file is written to a temporary name,
    read back (every grid and its active voxel count) and only then renamed over `path`
    (core/safe_write.py). The list is emptied once written, so that the grids' memory is
    free for the read-back. Returns the active voxel counts."""
    import openvdb
    names = [g.name for g in vgrids]
    if len(set(names)) != len(names):
        raise ValueError(f"two grids named alike: {names}")
    expected = {g.name: int(g.activeVoxelCount()) for g in vgrids}

    def verify(tmp):
        read = {g.name: int(g.activeVoxelCount()) for g in openvdb.readAll(tmp)[0]}
        if read != expected:
            raise ValueError("the VDB read back differs from what was written")

    with safe_write.replacing(path, verify, "VDB") as tmp:
        try:
            openvdb.write(tmp, grids=vgrids, metadata={"petct_format": FORMAT_VERSION})
        except (RuntimeError, ValueError) as e:
            raise OSError(str(e)) from None
        finally:
            vgrids.clear()
    return expected


def is_project_vdb(path: str) -> bool:
    """A VDB this project wrote (its file metadata names our format): one the commands may
    replace; any other file at a name they would write is left alone."""
    import openvdb
    try:
        return "petct_format" in dict(openvdb.readMetadata(path))
    except Exception:  # noqa: BLE001 - not a VDB, or unreadable: not ours
        return False


def file_sample_offset(path: str) -> float:
    """The Blender sampling offset the file's transforms were written for."""
    import openvdb
    offsets = {float(g.metadata.get("petct_sample_offset", 0.0))
               for g in openvdb.readAllGridMetadata(path)}
    return offsets.pop() if len(offsets) == 1 else float("nan")


def rewrite_sample_offset(path: str, sample_offset_voxels: float):
    """Rewrite the file's transforms for another Blender sampling offset (values untouched)."""
    import openvdb
    grids, _meta = openvdb.readAll(path)
    for g in grids:
        if "petct_affine" not in g.metadata:
            continue
        affine = np.array(json.loads(g["petct_affine"]))
        g.transform = openvdb.createLinearTransform(
            vdb_transform_mm(affine, sample_offset_voxels).T.tolist())
        g["petct_sample_offset"] = float(sample_offset_voxels)
    _write_atomic(path, grids)


def read_vdb(path: str, names=None) -> dict[str, Grid]:
    """Read the grids this project wrote (all, or those in `names` that the file holds),
    dense, with their affines and metadata."""
    import openvdb
    if names is None:
        grids, _meta = openvdb.readAll(path)
    else:
        held = {m.name for m in openvdb.readAllGridMetadata(path)}
        grids = [openvdb.read(path, n) for n in names if n in held]
    out = {}
    for g in grids:
        meta = dict(g.metadata)
        if "petct_shape" not in meta:
            continue
        shape = _checked_shape(g, meta, path)
        arr = empty_volume(shape)   # written once by openvdb: no huge-page stall (grid.empty_volume)
        g.copyToArray(arr, ijk=(0, 0, 0))
        affine = np.array(json.loads(meta["petct_affine"]))
        extra = {k[6:]: v for k, v in meta.items() if k.startswith("petct_")
                 and k[6:] not in ("modality", "units", "shape", "empty_below", "affine", "format",
                                      "sample_offset")}
        out[g.name] = Grid(arr, affine, stored_key(meta["petct_modality"]), meta["petct_units"],
                           float(g.background), float(meta["petct_empty_below"]), extra)
    return out


def _checked_shape(g, meta, path) -> tuple:
    """The grid's dense shape from its metadata, checked against its active voxels and the
    memory budget: the file's own word is not trusted with an allocation."""
    try:
        shape = tuple(int(n) for n in str(meta["petct_shape"]).split(","))
    except ValueError:
        raise InputError(f"VDB {limits.printable(path)}: grid {g.name} has a garbled shape") from None
    if len(shape) != 3 or min(shape) < 1:
        raise InputError(f"VDB {limits.printable(path)}: grid {g.name} has shape {shape}, not a 3D volume")
    if g.activeVoxelCount():
        lo, hi = g.evalActiveVoxelBoundingBox()
        if min(lo) < 0 or any(h >= s for h, s in zip(hi, shape)):
            raise InputError(f"VDB {limits.printable(path)}: grid {g.name} has voxels outside its shape {shape}")
    limits.check_allocation(shape, f"VDB {limits.printable(path)} grid {g.name}")
    return shape
