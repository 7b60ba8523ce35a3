"""End to end in Blender: phantom DICOM -> import -> Cycles/EEVEE vs the reference."""
import os

import numpy as np
import pytest

from conftest import import_phantom
from petct_fusion.addon.core.imageio import compare


@pytest.fixture(scope="module")
def imported(blender, tmp_path_factory):
    """The coarse phantom written as DICOM and imported through the user's path."""
    return import_phantom(tmp_path_factory, "study", 3, 6)


def test_import_writes_blend_and_relative_vdb(blender, imported):
    blend, info = imported
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    assert os.path.isfile(blend) and os.path.isfile(info["vdb"])
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    assert obj.data.filepath.startswith("//")
    assert obj.data.grids.load()
    assert {g.name for g in obj.data.grids} == {"ct", "pet"}
    assert obj.petct.pet.units == "SUVbw" and obj.petct.ct.units == "HU"
    from petct_fusion.addon.core import vdb
    meta = vdb.read_vdb(info["vdb"])["pet"].metadata
    assert meta["suv_rule"].startswith("BQML") and meta["suv_factor"] > 0
    assert meta["window_hi"] > meta["window_lo"]


def test_cycles_matches_reference(blender, imported):
    """SPEC 7 on the phantom: Cycles at 32 samples, 128x128, RMSE <= 0.02."""
    from petct_fusion.addon import commands
    scene = commands.open_blend(imported[0])
    cycles, _ = commands.render_image(scene, "cycles", (128, 128), 32)
    ref, _ = commands.render_image(scene, "reference", (128, 128))
    assert ref.max() > 0.2
    assert compare(cycles, ref)["rmse"] <= 0.02


def test_eevee_matches_reference_with_settings_from_the_data(blender, imported):
    """EEVEE with its volume grid chosen from the data (one depth sample per smallest voxel,
    per-pixel froxels, range clipped to the study) against the reference."""
    from petct_fusion.addon import commands
    scene = commands.open_blend(imported[0])
    eevee, _ = commands.render_image(scene, "eevee", (128, 128), 1)
    ref, _ = commands.render_image(scene, "reference", (128, 128))
    assert scene.eevee.volumetric_tile_size == "1" and scene.eevee.use_volume_custom_range
    assert compare(eevee, ref)["rmse"] < 0.01


def test_eevee_volume_settings_follow_view_and_data():
    from petct_fusion.addon.scene.render_settings import eevee_volume_settings
    small = eevee_volume_settings(128, 128, depth_range_m=0.3, min_spacing_mm=3.0)
    assert small["volumetric_samples"] == 100 and small["volumetric_tile_size"] == "1"
    big = eevee_volume_settings(1920, 1080, depth_range_m=0.5, min_spacing_mm=1.0)
    assert big["volumetric_samples"] == 256 and big["volumetric_tile_size"] in ("4", "8")


def test_property_edits_reach_the_render(blender, imported):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(imported[0])
    obj = study.find_study(scene)
    before, _ = commands.render_image(scene, "cycles", (24, 24), 4)
    obj.petct.fusion_ratio = 0.0  # CT alone
    obj.petct.ct.alpha_max = 0.0
    after, _ = commands.render_image(scene, "cycles", (24, 24), 4)
    assert before.max() > 0.1 and after.max() < 1e-6


def test_a_keyframed_property_animates_the_render(blender, imported):
    """Node inputs follow the study's properties through drivers, so keyframes reach renders."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(imported[0])
    obj = study.find_study(scene)
    obj.petct.fusion_ratio = 0.0
    obj.petct.keyframe_insert("fusion_ratio", frame=1)
    obj.petct.fusion_ratio = 1.0
    obj.petct.keyframe_insert("fusion_ratio", frame=2)
    frames = []
    for frame in (1, 2):
        scene.frame_set(frame)
        frames.append(commands.render_image(scene, "cycles", (24, 24), 4)[0])
    ct_alone, pet_alone = frames
    # Frame 1 shows CT alone (grey), frame 2 PET alone (hot: red above green and blue).
    assert np.abs(ct_alone[..., 0] - ct_alone[..., 2]).max() < 0.02
    assert (pet_alone[..., 0] - pet_alone[..., 2]).max() > 0.1


def test_material_rebuild_is_idempotent(blender, imported):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.nodes.material import build_study_material
    scene = commands.open_blend(imported[0])
    obj = study.find_study(scene)
    groups_before = sorted(ng.name for ng in blender.data.node_groups)
    build_study_material(obj)
    build_study_material(obj)
    assert sorted(ng.name for ng in blender.data.node_groups) == groups_before
    assert len([m for m in blender.data.materials if m.name.startswith("PETCT")]) == 1


@pytest.mark.parametrize("engine", ["cycles", "eevee", "reference"])
@pytest.mark.parametrize("case", ["pet_partly_outside_ct", "anisotropic", "camera_inside"])
def test_hard_cases_render_without_nan(blender, empty_scene, tmp_path, engine, case):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import phantom
    kw = {"ct_spacing_mm": (4, 4, 4), "pet_spacing_mm": (8, 8, 8), "noise": False}
    if case == "pet_partly_outside_ct":
        kw["pet_offset_mm"] = (120.0, 0.0, 60.0)
    if case == "anisotropic":
        kw["ct_spacing_mm"] = (2.5, 4.0, 9.0)
    ph = phantom.make_phantom(**kw)
    scene = empty_scene
    study.create_study_object([ph.ct, ph.pet], str(tmp_path / "s.vdb"))
    from petct_fusion.addon.core.slicing import study_box
    lo, hi = study_box([ph.ct, ph.pet])
    cam = study.setup_camera(scene, lo, hi)
    if case == "camera_inside":
        cam.location = (0.0, -0.03, 0.02)
        cam.data.clip_start = 0.001
    image, _ = commands.render_image(scene, engine, (20, 16), 4)
    assert image.shape == (16, 20, 3)
    assert np.isfinite(image).all()
    assert image.max() > 0.005


@pytest.fixture(scope="module")
def ibsi_study(blender, tmp_path_factory):
    from conftest import shared_data_path
    from petct_fusion.addon import commands
    root = shared_data_path("ibsi_sts001_petct_mr", "dicom")
    blend = str(tmp_path_factory.mktemp("ibsi") / "ibsi.blend")
    commands.import_study(os.path.join(root, "CT", "image"), os.path.join(root, "PET", "image"), blend,
                          log=lambda m: None)
    return blend


@pytest.mark.parametrize("engine, samples, bound", [("cycles", 32, 0.02), ("eevee", 1, 0.01)])
def test_real_study_engines_match_reference_at_128(blender, ibsi_study, engine, samples, bound):
    """SPEC 7 on real data: the IBSI PET/CT, 128x128, default look, scene camera."""
    from petct_fusion.addon import commands
    scene = commands.open_blend(ibsi_study)
    image, _ = commands.render_image(scene, engine, (128, 128), samples)
    ref, _ = commands.render_image(scene, "reference", (128, 128))
    assert ref.max() > 0.1
    assert compare(image, ref)["rmse"] <= bound
