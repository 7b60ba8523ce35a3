"""`denoise`: a denoised grid added to the study (Blender side); the original is kept and
LH classification reads the denoised grid."""
import json
import os

import numpy as np
import pytest

from conftest import import_phantom, run_python


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "denoise", 4, 8)[0]


def test_cli_adds_a_denoised_grid_and_keeps_the_original(study_blend, tmp_path):
    out = tmp_path / "denoised.blend"
    proc = run_python(["-m", "petct_fusion", "denoise", study_blend, "--method", "diffusion",
                       "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    assert record["grid"] == "ct_denoised" and record["noise_sd"] > 0
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    grids = vdb.read_vdb(record["vdb"])
    assert {"ct", "pet", "ct_denoised"} <= set(grids)
    ct, dn = grids["ct"].values, grids["ct_denoised"].values
    assert dn.shape == ct.shape and np.isfinite(dn).all() and not np.array_equal(dn, ct)
    assert np.allclose(grids["ct_denoised"].affine, grids["ct"].affine)
    assert grids["ct_denoised"].metadata["denoised_by"] == "diffusion"
    # The input study is untouched; classification of the output reads the denoised grid.
    assert set(vdb.read_vdb(study.vdb_path_for(study_blend))) == {"ct", "pet"}
    rec = commands.classify_study(str(out), method="gradient")
    after = vdb.read_vdb(rec["vdb"])
    assert {"ct", "ct_denoised", "ct_fl", "ct_fh"} <= set(after)
    inner = after["ct_fl"].values == after["ct_fh"].values
    assert np.allclose(after["ct_fl"].values[inner], dn[inner], atol=1e-3)


def test_cli_rejects_bad_arguments(study_blend):
    proc = run_python(["-m", "petct_fusion", "denoise", study_blend, "--method", "magic"])
    assert proc.returncode != 0 and "magic" in proc.stderr
    proc = run_python(["-m", "petct_fusion", "denoise", study_blend, "--noise-sd", "-1"])
    assert proc.returncode != 0 and "noise-sd" in proc.stderr


def test_operator_denoises_in_place(study_blend):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    with bpy.context.temp_override(active_object=obj, object=obj):
        assert bpy.ops.petct.denoise(method="mlp", modality="pet") == {"FINISHED"}
    grids = vdb.read_vdb(bpy.path.abspath(obj.data.filepath))
    assert {"ct", "pet", "pet_denoised"} <= set(grids)
    image, _ = commands.render_image(scene, "preview", (32, 32))
    assert np.isfinite(image).all() and image.max() > 0
    os.remove(bpy.path.abspath(obj.data.filepath))   # leave the module's study as imported
    commands.open_blend(study_blend)
