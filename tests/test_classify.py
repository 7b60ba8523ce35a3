"""`classify`: LH classification of a study from the command line (Blender side)."""
import json
import os

import numpy as np
import pytest

from conftest import import_phantom, run_python


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "classify", 4, 8)[0]


def test_classify_adds_fl_fh_grids_histogram_and_proposal(study_blend, tmp_path):
    out = tmp_path / "classified.blend"
    proc = run_python(["-m", "petct_fusion", "classify", study_blend, "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    assert os.path.isfile(record["histogram"]) and os.path.isfile(record["vdb"])
    assert any(r["kind"] == "material" for r in record["regions"])
    from petct_fusion.addon import commands, study
    from petct_fusion.addon.core import vdb
    grids = vdb.read_vdb(record["vdb"])
    assert {"ct", "pet", "ct_fl", "ct_fh"} <= set(grids)
    fl, fh, ct = grids["ct_fl"].values, grids["ct_fh"].values, grids["ct"].values
    assert np.all(fl <= fh + 1e-3) and np.allclose(grids["ct_fl"].affine, grids["ct"].affine)
    scene = commands.open_blend(str(out))
    obj = study.find_study(scene)
    assert json.loads(obj["petct_lh"])["method"] == "region"
    # The original study is untouched and still renders the same way.
    assert set(vdb.read_vdb(commands.vdb_path_for(study_blend))) == {"ct", "pet"}
    image, _ = commands.render_image(scene, "preview", (32, 32))
    assert np.isfinite(image).all()


def test_classify_rejects_bad_arguments(study_blend):
    proc = run_python(["-m", "petct_fusion", "classify", study_blend, "--method", "magic"])
    assert proc.returncode != 0 and "magic" in proc.stderr
    proc = run_python(["-m", "petct_fusion", "classify", study_blend, "--depth-groups", "0"])
    assert proc.returncode != 0 and "depth-groups" in proc.stderr


def test_operator_classifies_in_place_and_shows_the_histogram(study_blend):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands, study
    from petct_fusion.addon.core import vdb
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    with bpy.context.temp_override(active_object=obj, object=obj):
        assert bpy.ops.petct.classify_lh(method="gradient") == {"FINISHED"}
    grids = vdb.read_vdb(bpy.path.abspath(obj.data.filepath))
    assert {"ct", "pet", "ct_fl", "ct_fh"} <= set(grids)
    assert any(name.endswith("_lh_ct.png") for name in bpy.data.images.keys())
    # The preview still shows the study (FL/FH grids are not uploaded as modalities).
    image, _ = commands.render_image(scene, "preview", (32, 32))
    assert np.isfinite(image).all() and image.max() > 0


def test_operator_reports_a_missing_grid_and_changes_nothing(study_blend):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands, study
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    path = obj.data.filepath
    os.rename(bpy.path.abspath(path), bpy.path.abspath(path) + ".away")
    try:
        # Background mode turns the operator's error report into an exception.
        with bpy.context.temp_override(active_object=obj, object=obj), \
                pytest.raises(RuntimeError, match="VDB file is missing"):
            bpy.ops.petct.classify_lh()
        assert obj.data.filepath == path and "petct_lh" not in obj
    finally:
        os.rename(bpy.path.abspath(path) + ".away", bpy.path.abspath(path))
