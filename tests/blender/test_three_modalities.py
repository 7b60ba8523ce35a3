"""A third image: the IBSI MR T1 imported beside the CT and PET as the study's
"mr" grid, fused by transfer.fusion_shares (SPEC 5 when its share is 0) in the reference,
the preview and the node groups alike; CT+PET+MR or any two."""
import os

import numpy as np
import pytest

from petct_fusion.addon.core import modality, reference
from petct_fusion.addon.core.camera import CameraModel
from petct_fusion.addon.core.grid import Grid
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.presets import default_params, mr_style
from petct_fusion.addon.core.transfer import FusionParams, fuse_shares, fusion_shares

SIZE = (96, 96)


def spec5_fuse(alpha_ct, rgb_ct, alpha_pet, rgb_pet, ratio: float):
    """SPEC 5's two-image fusion written out as the spec states it (the oracle for the
    renderers' fusion by shares): w = (1 - r, r) * alpha, alpha_f = sum w, C_f = sum w C / alpha_f."""
    w_ct, w_pet = (1.0 - ratio) * np.asarray(alpha_ct, float), ratio * np.asarray(alpha_pet, float)
    alpha_f = w_ct + w_pet
    premult = w_ct[..., None] * np.asarray(rgb_ct) + w_pet[..., None] * np.asarray(rgb_pet)
    safe = np.where(alpha_f > 0, alpha_f, 1.0)
    return alpha_f, np.where(alpha_f[..., None] > 0, premult / safe[..., None], 0.0)


def test_the_shares_are_spec_5_without_an_mr_and_sum_to_one():
    rng = np.random.default_rng(3)
    a_ct, a_pet, a_mr = rng.random((3, 50))
    c_ct, c_pet, c_mr = rng.random((3, 50, 3))
    for r in (0.0, 0.3, 0.7, 1.0):
        shares = fusion_shares(r, 0.0)
        assert shares == {"ct": 1.0 - r, "pet": r, "mr": 0.0}
        alpha, rgb = fuse_shares({"ct": (a_ct, c_ct), "pet": (a_pet, c_pet), "mr": (a_mr, c_mr)}, shares)
        alpha2, rgb2 = spec5_fuse(a_ct, c_ct, a_pet, c_pet, r)
        assert np.allclose(alpha, alpha2) and np.allclose(rgb, rgb2)
        for m in (0.0, 0.25, 1.0):
            shares = fusion_shares(r, m)
            assert sum(shares.values()) == pytest.approx(1.0) and shares["mr"] == m
            alpha, _ = fuse_shares({"ct": (a_ct, c_ct), "pet": (a_pet, c_pet), "mr": (a_mr, c_mr)}, shares)
            assert alpha.max() <= 1.0


def test_parameters_with_an_mr_round_trip_and_its_share_counts_only_with_its_style():
    p = default_params()
    p.mr_weight = 0.4
    assert "mr" not in p.styles and p.shares()["mr"] == 0.0   # no MR image: SPEC 5 as it is
    p.styles["mr"] = mr_style(_mr_grid())
    back = FusionParams.from_dict(p.to_dict())
    assert back == p and set(back.styles) == {"ct", "pet", "mr"}
    assert back.shares()["mr"] == 0.4


def _mr_grid() -> Grid:
    """A small MR-like volume: a bright shell (fat) round a mid-grey core (muscle), in
    arbitrary units, 2 mm voxels, zero (no signal) outside."""
    n = 32
    x = (np.indices((n, n, n)) - (n - 1) / 2.0) * 2.0
    r = np.sqrt((x ** 2).sum(0))
    values = np.where(r < 20, 350.0, 0.0) + np.where((r >= 20) & (r < 28), 1000.0, 0.0)
    affine = np.diag([2e-3, 2e-3, 2e-3, 1.0])
    affine[:3, 3] = -(n - 1) * 1e-3
    mr = modality.MR
    return Grid(values.astype(np.float32), affine, mr.key, mr.units, mr.background, mr.empty_below, {})


def _camera() -> CameraModel:
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 0.3)
    return CameraModel(pose, 40, 40, "PERSP", 50.0, 36.0, 24.0, "AUTO", 1.0, 0.0, 0.0, 0.01, 10.0)


def test_an_mr_at_full_share_renders_as_its_grid_alone_would():
    """The reference's MR path is the CT path with the MR's own style: an MR at share 1
    gives the image of the same grid and style in the CT's place at share 1."""
    g = _mr_grid()
    style = mr_style(g)
    assert style.window_lo < 400 < style.spike.centre <= 1000 <= style.window_hi
    params = default_params()
    params.styles["mr"], params.mr_weight = style, 1.0
    as_mr = reference.render({"mr": g}, params, _camera())
    as_ct = reference.render({"ct": g}, FusionParams({"ct": style}, 0.0, params.unit_distance_mm), _camera())
    assert as_mr.max() > 0.05
    assert np.abs(as_mr - as_ct).max() < 1e-12
    params.mr_weight = 0.0                         # no share: nothing shows
    assert reference.render({"mr": g}, params, _camera()).max() == 0.0


# ---------------------------------------------------------------- in Blender, on the IBSI study

def _ibsi(*parts):
    from conftest import shared_data_path
    return shared_data_path("ibsi_sts001_petct_mr", "dicom", *parts)


@pytest.fixture(scope="module")
def three(blender, tmp_path_factory):
    from petct_fusion.addon import commands
    blend = str(tmp_path_factory.mktemp("three") / "three.blend")
    record = commands.import_study(_ibsi("CT", "image"), _ibsi("PET", "image"), blend, log=lambda m: None,
                                   mr_path=_ibsi("MR_T1", "image"))
    return blend, record


def _renders(scene, engines=("reference", "preview", "eevee")):
    from petct_fusion.addon import commands
    return {e: commands.render_image(scene, e, SIZE, 1)[0] for e in engines}


def test_the_mr_is_the_studys_third_grid(blender, three):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    blend, record = three
    assert record["grids"] == {"ct": [198, 202, 59], "pet": [41, 43, 59], "mr": [174, 158, 59]}
    obj = study.find_study(commands.open_blend(blend))
    grids = vdb.read_vdb(blender.path.abspath(obj.data.filepath))
    assert sorted(grids) == ["ct", "mr", "pet"] and grids["mr"].units == "a.u."
    p = obj.petct
    assert p.has_mr() and p.mr_weight == pytest.approx(0.3) and p.mr.units == "a.u."
    assert 0.0 < p.mr.window_lo < p.mr.centre < p.mr.window_hi   # from the MR's own signal
    assert "mr" in p.to_params().styles
    nodes = obj.data.materials[0].node_tree.nodes
    assert nodes.get("MR Spike") is not None and nodes.get("MR LUT") is not None


def test_ct_pet_and_mr_fused_alike_in_reference_preview_and_eevee(blender, three):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(three[0])
    images = _renders(scene)
    ref = images["reference"]
    assert ref.max() > 0.1
    assert compare(images["preview"], ref)["rmse"] <= 0.01     # measured 0.0020
    assert compare(images["eevee"], ref)["rmse"] <= 0.01       # measured 0.0030
    study.find_study(scene).petct.mr_weight = 0.0               # the MR's share is what it shows
    without = _renders(scene, ("reference", "preview"))
    assert compare(without["reference"], ref)["rmse"] > 0.05    # measured 0.10
    assert compare(without["preview"], without["reference"])["rmse"] <= 0.01


def test_pet_and_mr_without_the_ct(blender, three):
    """Fusion ratio 1 gives the CT no share: PET and MR alone, every renderer alike."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(three[0])
    obj = study.find_study(scene)
    obj.petct.fusion_ratio = 1.0
    images = _renders(scene)
    ref = images["reference"]
    assert ref.max() > 0.1
    assert compare(images["preview"], ref)["rmse"] <= 0.01
    assert compare(images["eevee"], ref)["rmse"] <= 0.01


def test_ct_and_mr_without_a_pet(blender, tmp_path):
    from petct_fusion.addon import commands
    blend = str(tmp_path / "ct_mr.blend")
    record = commands.import_study(_ibsi("CT", "image"), None, blend, log=lambda m: None,
                                   mr_path=_ibsi("MR_T1", "image"))
    assert sorted(record["grids"]) == ["ct", "mr"]
    images = _renders(commands.open_blend(blend))
    ref = images["reference"]
    assert ref.max() > 0.05
    assert compare(images["preview"], ref)["rmse"] <= 0.01
    assert compare(images["eevee"], ref)["rmse"] <= 0.01


def test_cli_and_operator_import_the_same_three_modality_study(blender, empty_scene, tmp_path):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    bpy = blender
    cli_blend = str(tmp_path / "cli" / "s.blend")
    commands.import_study(_ibsi("CT", "image"), _ibsi("PET", "image"), cli_blend, log=lambda m: None,
                          mr_path=_ibsi("MR_T1", "image"))
    cli_obj = study.find_study(bpy.context.scene)
    cli_grids = vdb.read_vdb(bpy.path.abspath(cli_obj.data.filepath))
    cli_params = cli_obj.petct.to_params().to_dict()
    scene = commands.clear_scene()
    assert bpy.ops.petct.import_study(directory=_ibsi("CT", "image"), pet_directory=_ibsi("PET", "image"),
                                      mr_directory=_ibsi("MR_T1", "image")) == {"FINISHED"}
    op_obj = study.find_study(scene)
    op_grids = vdb.read_vdb(bpy.path.abspath(op_obj.data.filepath))
    assert sorted(op_grids) == sorted(cli_grids) == ["ct", "mr", "pet"]
    for name, g in cli_grids.items():
        o = op_grids[name]
        assert np.allclose(o.affine, g.affine) and np.array_equal(o.values, g.values)
        assert o.metadata == g.metadata and o.units == g.units
    assert op_obj.petct.to_params().to_dict() == cli_params


def test_an_mr_sweep_needs_an_mr(blender, tmp_path):
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    from petct_fusion.addon.core.errors import InputError
    blend = str(tmp_path / "ct.blend")
    commands.import_study(_ibsi("CT", "image"), None, blend, log=lambda m: None)
    scene = commands.open_blend(blend)
    with pytest.raises(InputError, match="no MR grid"):
        animate.plan_animation(scene, "tf-sweep", 2, str(tmp_path / "frames"), modality="mr")
    assert not os.path.exists(tmp_path / "frames")


def test_lh_classifies_the_mr_and_every_renderer_draws_its_regions(blender, three, tmp_path):
    """The MR classified by the LH histogram like a CT: its FL/FH grids join the study, and
    its regions (the third LH slot of the preview, the MR branch of the material) draw alike."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    out = str(tmp_path / "lh.blend")
    record = commands.classify_study(three[0], out, modality="mr", device="cpu")
    assert record["modality"] == "mr" and any(r["kind"] == "boundary" for r in record["regions"])
    scene = commands.open_blend(out)
    props = study.find_study(scene).petct
    assert props.lh_modality == "mr" and len(props.lh_regions) > 0
    props.lh_enabled = True
    images = {e: commands.render_image(scene, e, (64, 64), 1)[0] for e in ("reference", "preview", "eevee")}
    ref = images["reference"]
    # The bounds of the CT's LH renders (test_classify: FL/FH jump within a voxel).
    assert compare(images["preview"], ref)["rmse"] <= 0.035     # measured 0.0058
    assert compare(images["eevee"], ref)["rmse"] <= 0.05        # measured 0.021
