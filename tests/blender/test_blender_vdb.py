"""VDB writing and Blender's sampling of each grid at its own transform."""
import os

import numpy as np
import pytest

from conftest import front_ortho_camera
from petct_fusion.addon.core.grid import Grid, scaled_affine


def _blob_study(blender, tmp_path, pet_offset_mm):
    from petct_fusion.addon.scene import study
    ct = Grid(np.full((20, 20, 20), 100.0), scaled_affine((2, 2, 2), (-19, -19, -19)), "ct", "HU", -1000, -975)
    p = np.zeros((5, 5, 5))
    p[1:4, 1:4, 1:4] = 10.0
    pet = Grid(p, scaled_affine((4, 4, 4), np.asarray(pet_offset_mm) - 8), "pet", "SUVbw", 0, 0.05)
    obj = study.create_study_object([ct, pet], str(tmp_path / "blob.vdb"))
    props = obj.petct
    props.ct.alpha_min = props.ct.alpha_max = 0.0
    pp = props.pet
    pp.centre, pp.left_width, pp.right_width, pp.alpha_min, pp.alpha_max = 10, 10, 0, 0, 0.5
    pp.lut, pp.window_lo, pp.window_hi = "grayscale", 0, 10
    props.fusion_ratio = 1.0
    scene = blender.context.scene
    cam = blender.data.objects.new("cam", blender.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.data.type, cam.data.ortho_scale = "ORTHO", 0.048
    cam.matrix_world = __import__("mathutils").Matrix(front_ortho_camera(48, 48, 0.048, 0.2).matrix_world)
    return scene, obj


def _centroid(img):
    w = img.sum(-1)
    ys, xs = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    return (xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()


@pytest.mark.parametrize("written_by_other_blender_line", [False, True])
def test_pet_grid_offset_renders_where_it_should(blender, empty_scene, tmp_path,
                                                 written_by_other_blender_line):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    from petct_fusion.addon.core.imageio import compare
    offset = (8.0, 0.0, -6.0)  # mm: to the patient's left and down
    scene, obj = _blob_study(blender, tmp_path, offset)
    path = str(tmp_path / "blob.vdb")
    if written_by_other_blender_line:  # as if imported under 4.5 and rendered under 5.x, or back
        vdb.rewrite_sample_offset(path, -0.5 - study.sample_offset_voxels())
    cycles, _ = commands.render_image(scene, "cycles", (48, 48), 32)
    ref, _ = commands.render_image(scene, "reference", (48, 48))
    expect = ((0.5 + offset[0] / 48) * 48 - 0.5, (0.5 - offset[2] / 48) * 48 - 0.5)
    assert _centroid(ref) == pytest.approx(expect, abs=0.05)
    assert _centroid(cycles) == pytest.approx(expect, abs=0.1)
    assert compare(cycles, ref)["rmse"] < 0.01
    assert vdb.file_sample_offset(path) == study.sample_offset_voxels()


def test_vdb_round_trip_is_sparse_and_anonymous(blender, tmp_path):
    import openvdb
    from petct_fusion.addon.core import vdb
    v = np.full((16, 16, 16), -1000.0, np.float32)
    v[4:8, 4:8, 4:8] = 40.0
    v[0, 0, 0] = np.nan
    v[1, 1, 1] = -1010.0  # air noise: empty space
    ct = Grid(v, scaled_affine((1, 1, 2)), "ct", "HU", -1000, -975,
              {"series_uid_hash": "abc123", "suv_rule": "n/a"})
    path = str(tmp_path / "s.vdb")
    counts = vdb.write_vdb(path, [ct])
    assert counts == {"ct": 64}
    assert os.listdir(tmp_path) == ["s.vdb"]  # no partial file left behind
    back = vdb.read_vdb(path)["ct"]
    assert back.units == "HU" and back.empty_below == -975
    assert back.metadata["series_uid_hash"] == "abc123"
    np.testing.assert_allclose(back.affine, ct.affine)
    assert back.values[0, 0, 0] == -1000 and back.values[5, 5, 5] == 40
    grids, _ = openvdb.readAll(path)
    meta = " ".join(str(x) for x in dict(grids[0].metadata).values())
    assert "DOE" not in meta.upper() and "PID-" not in meta.upper()


def test_vdb_fill_slab_by_slab_keeps_every_value_and_empties_the_rest(blender, tmp_path, monkeypatch):
    """The write prepares the values a slab at a time (vdb.fill): with slabs of one leaf
    node (8 along i) over an i extent that is not a multiple of 8, every kept voxel reads
    back as written and NaN, +-inf and values below empty_below become inactive background."""
    from petct_fusion.addon.core import vdb
    monkeypatch.setattr(vdb, "FILL_SLAB_VOXELS", 1)
    rng = np.random.default_rng(3)
    v = rng.uniform(-1100.0, 400.0, (21, 13, 9)).astype(np.float32)
    v[0, 0, 0], v[8, 1, 2], v[20, 12, 8], v[9, 3, 4] = np.nan, np.inf, -np.inf, -975.0
    ct = Grid(v, scaled_affine((1, 1, 2)), "ct", "HU", -1000, -975)
    kept = np.isfinite(v) & (v >= -975.0)
    path = str(tmp_path / "fill.vdb")
    assert vdb.write_vdb(path, [ct]) == {"ct": int(kept.sum())}
    back = vdb.read_vdb(path)["ct"].values
    np.testing.assert_array_equal(back[kept], v[kept])
    assert np.all(back[~kept] == -1000.0)
