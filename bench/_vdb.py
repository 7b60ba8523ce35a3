"""Shared by benchmarks: a grid as sparse VDB and as an all-active VDB (the dense baseline)."""
import os

from petct_fusion.addon.host.bundled import ensure_bundled_modules
from petct_fusion.addon.core import vdb


def all_active_grid(grid):
    """The dense baseline: the same values with a background no voxel holds, so all stay active."""
    ensure_bundled_modules()
    import openvdb
    dense = openvdb.FloatGrid(3.0e38)
    vdb.fill(dense, grid)
    dense.name = grid.modality.lower()
    return dense


def sparse_and_dense(grid, folder: str) -> dict:
    ensure_bundled_modules()
    import openvdb
    sparse_path = os.path.join(folder, "sparse.vdb")
    dense_path = os.path.join(folder, "dense.vdb")
    counts = vdb.write_vdb(sparse_path, [grid])
    dense = all_active_grid(grid)
    openvdb.write(dense_path, grids=[dense])
    sparse_grid = vdb.to_vdb_grid(grid)
    return {"sparse_active_voxels": list(counts.values())[0], "dense_active_voxels": int(dense.activeVoxelCount()),
            "sparse_memory_mb": round(sparse_grid.memUsage() / 1e6, 2),
            "dense_array_mb": round(grid.values.size * 4 / 1e6, 2),
            "all_active_vdb_memory_mb": round(dense.memUsage() / 1e6, 2),
            "sparse_file_mb": round(os.path.getsize(sparse_path) / 1e6, 2),
            "dense_file_mb": round(os.path.getsize(dense_path) / 1e6, 2)}
