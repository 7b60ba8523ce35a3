"""Phantom and real CT/PET as VDB: active voxels, memory, file size and write time, sparse
(empty space inactive) against dense (a float32 array; and a VDB with every voxel active), in one run."""
import os
import tempfile

import sys

import bpy

from petct_fusion.addon.host.bundled import ensure_bundled_modules
from petct_fusion.addon.core import phantom, vdb
from petct_fusion.addon.core.records import emit, median_seconds

ensure_bundled_modules()
import openvdb  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _vdb import all_active_grid  # noqa: E402


SHARED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data")
REAL = [("ibsi_sts001 CT", "ibsi_sts001_petct_mr/dicom/CT", "ct"),
        ("ibsi_sts001 PET (cropped)", "ibsi_sts001_petct_mr/dicom/PET", "pet"),
        ("mirp_sts001 whole-body PET", "mirp_sts001_wholebody_pet", "pet")]


def cases():
    ph = phantom.make_phantom()  # the demo phantom: CT 1 mm, PET 4 mm
    yield "phantom CT", ph.ct
    yield "phantom PET", ph.pet
    from petct_fusion.addon.core import loaders
    for label, rel, modality in REAL:
        path = os.path.join(SHARED, rel)
        if os.path.exists(path):
            yield label, loaders.load_volume(path, modality)[0]


def main():
    with tempfile.TemporaryDirectory() as tmp:
        for label, grid in cases():
            name = grid.modality.lower()
            sparse_path, dense_path = os.path.join(tmp, f"{name}_s.vdb"), os.path.join(tmp, f"{name}_d.vdb")
            t_sparse, counts = median_seconds(lambda: vdb.write_vdb(sparse_path, [grid]))
            def write_dense():
                g = all_active_grid(grid)
                openvdb.write(dense_path, grids=[g])
                return g.activeVoxelCount(), g.memUsage()
            t_dense, (dense_active, dense_mem) = median_seconds(write_dense)
            sparse_mem = vdb.to_vdb_grid(grid).memUsage()
            sparse_active = list(counts.values())[0]
            s_mb, d_mb = os.path.getsize(sparse_path) / 1e6, os.path.getsize(dense_path) / 1e6
            emit({"bench": "vdb_sparsity", "case": f"{label} {'x'.join(map(str, grid.shape))} {grid.units}",
                  "blender": bpy.app.version_string, "voxels": int(grid.values.size),
                  "sparse_active_voxels": sparse_active, "dense_active_voxels": int(dense_active),
                  "active_ratio": round(sparse_active / dense_active, 4),
                  "sparse_memory_mb": round(sparse_mem / 1e6, 2),
                  "dense_array_mb": round(grid.values.size * 4 / 1e6, 2),
                  "memory_ratio_vs_dense_array": round(sparse_mem / (grid.values.size * 4), 4),
                  "all_active_vdb_memory_mb": round(dense_mem / 1e6, 2),
                  "sparse_file_mb": round(s_mb, 2), "dense_file_mb": round(d_mb, 2),
                  "file_ratio": round(s_mb / d_mb, 4),
                  "sparse_write_seconds": round(t_sparse, 3), "dense_write_seconds": round(t_dense, 3),
                  "write_time_ratio": round(t_sparse / t_dense, 3)})


if __name__ == "__main__":
    main()
