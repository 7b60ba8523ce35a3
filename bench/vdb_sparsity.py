"""Phantom CT and PET as VDB: active voxels, file size and write time, sparse (inactive
empty space) against dense (every voxel active), in one run."""
import os
import tempfile

import bpy

from petct_fusion.addon.bundled import ensure_bundled_modules
from petct_fusion.addon.core import phantom, vdb
from petct_fusion.addon.core.records import emit, median_seconds

ensure_bundled_modules()
import openvdb  # noqa: E402


def dense_grid(grid):
    """Baseline: the same values with a background no voxel holds, so all stay active."""
    g = openvdb.FloatGrid(3.0e38)
    g.copyFromArray(vdb.sparse_values(grid), ijk=(0, 0, 0), tolerance=0.0)
    g.name = grid.modality.lower()
    return g


def main():
    ph = phantom.make_phantom()  # the demo phantom: CT 1 mm, PET 4 mm
    with tempfile.TemporaryDirectory() as tmp:
        for grid in (ph.ct, ph.pet):
            name = grid.modality.lower()
            sparse_path, dense_path = os.path.join(tmp, f"{name}_s.vdb"), os.path.join(tmp, f"{name}_d.vdb")
            t_sparse, counts = median_seconds(lambda: vdb.write_vdb(sparse_path, [grid]))
            def write_dense():
                g = dense_grid(grid)
                openvdb.write(dense_path, grids=[g])
                return g.activeVoxelCount()
            t_dense, dense_active = median_seconds(write_dense)
            sparse_active = list(counts.values())[0]
            s_mb, d_mb = os.path.getsize(sparse_path) / 1e6, os.path.getsize(dense_path) / 1e6
            emit({"bench": "vdb_sparsity", "case": f"phantom {grid.modality} {'x'.join(map(str, grid.shape))}",
                  "blender": bpy.app.version_string, "voxels": int(grid.values.size),
                  "sparse_active_voxels": sparse_active, "dense_active_voxels": int(dense_active),
                  "active_ratio": round(sparse_active / dense_active, 4),
                  "sparse_file_mb": round(s_mb, 2), "dense_file_mb": round(d_mb, 2),
                  "file_ratio": round(s_mb / d_mb, 4),
                  "sparse_write_seconds": round(t_sparse, 3), "dense_write_seconds": round(t_dense, 3),
                  "write_time_ratio": round(t_sparse / t_dense, 3)})


if __name__ == "__main__":
    main()
