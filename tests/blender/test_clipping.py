"""Cutaways in every renderer: the box clip and the clip plane (core/clipping.py)
in the reference, the preview, EEVEE and Cycles, on the hard-case study, against the same
bounds as the unclipped renders; the hard cases of a plane through a voxel centre, a box
thinner than a voxel and a clip that removes everything."""
import numpy as np
import pytest

from petct_fusion.addon.core import clipping
from petct_fusion.addon.core.imageio import compare
from helpers import BOUND, SIZE

# The hard-case study's box of voxel centres in object space (mm): CT -30..30, PET 12..68 in x.
X_LO, X_HI = -30.0, 68.0
# Cycles at a cut face: 0.012 on the box case at 24 px (it was 0.034 while Cycles drew pixel
# areas against the reference's centres); the cut lies where the reference has it (moving the
# reference's cut by 1 mm raised the RMSE to 0.043).


def _x_offset(x_mm):
    """The plane offset (-1..1) that puts a plane with normal +x at x_mm."""
    centre, half = (X_LO + X_HI) / 2, (X_HI - X_LO) / 2
    return (x_mm - centre) / half


CASES = {
    "box": dict(clip_min=(0.1, 0.4, 0.2), clip_max=(0.8, 1.0, 0.9)),
    "oblique_plane": dict(use_clip_plane=True, clip_plane_normal=(1.0, -1.0, 0.5), clip_plane_offset=0.1),
    "box_and_plane": dict(clip_min=(0.0, 0.3, 0.0), use_clip_plane=True, clip_plane_normal=(0.3, 0.0, 1.0),
                          clip_plane_offset=0.2),
    "plane_through_a_voxel_centre": dict(use_clip_plane=True, clip_plane_normal=(1.0, 0.0, 0.0),
                                         clip_plane_offset=_x_offset(2.0)),
    # a 2 mm slab (half a CT voxel) facing the camera, which looks along +y (y: -30..30 mm)
    "box_thinner_than_a_voxel": dict(clip_min=(0.0, 0.5, 0.0), clip_max=(1.0, 0.5 + 2.0 / 60.0, 1.0)),
    "removes_everything": dict(use_clip_plane=True, clip_plane_normal=(1.0, 0.0, 0.0), clip_plane_offset=-1.0),
}


def _apply(obj, settings):
    for name, value in settings.items():
        setattr(obj.petct, name, value)


def _perspective(scene):
    cam = scene.camera
    cam.data.type, cam.data.lens, cam.data.sensor_width = "PERSP", 90.0, 36.0


# ------------------------------------------------------------------ the definition

def test_ray_intervals_agree_with_the_point_test():
    """The reference's analytic interval and the preview's / material's point test are one
    definition: points sampled along random rays are kept exactly inside the interval."""
    rng = np.random.default_rng(3)
    turn = np.eye(4)
    a = np.radians(30)
    turn[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    turn[:3, :3] *= 0.001
    turn[:3, 3] = (0.01, -0.02, 0.03)
    clip = clipping.study_clip((-30, -20, -10), (30, 20, 10), turn, (0.2, 0.1, 0.0), (0.9, 0.8, 1.0),
                               True, (1.0, 2.0, -0.5), 0.15)
    origins = rng.normal(0, 0.1, (500, 3))
    dirs = rng.normal(0, 1, (500, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t0, t1 = clip.ray_interval(origins, dirs)
    ts = np.linspace(-0.5, 0.5, 2001)
    pts = origins[:, None, :] + dirs[:, None, :] * ts[None, :, None]
    kept = clip.keep_world(pts.reshape(-1, 3)).reshape(500, -1)
    inside = (ts[None, :] >= t0[:, None] - 1e-9) & (ts[None, :] <= t1[:, None] + 1e-9)
    assert (kept == inside).mean() > 0.9995   # the rest sit on an edge within rounding
    assert kept.any() and not kept.all()


def test_a_clip_with_nothing_to_cut_is_none_and_swapped_ends_are_ordered():
    assert clipping.study_clip((0, 0, 0), (1, 1, 1), np.eye(4)) is None
    clip = clipping.study_clip((0, 0, 0), (10, 10, 10), np.eye(4), (0.8, 0, 0), (0.2, 1, 1))
    assert np.allclose(clip.box_lo, [2, 0, 0]) and np.allclose(clip.box_hi, [8, 10, 10])
    assert clipping.study_clip((0, 0, 0), (1, 1, 1), np.eye(4), use_plane=True, normal=(0, 0, 0)) is None


# ------------------------------------------------------------------ every renderer

@pytest.mark.parametrize("camera", ["ortho", "perspective"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_clipped_study_in_every_renderer(hard_study, case, camera):  # noqa: F811
    from petct_fusion.addon import commands
    scene, obj = hard_study("pet_partly_outside_ct")
    if camera == "perspective":
        _perspective(scene)
    full, _ = commands.render_image(scene, "reference", SIZE)
    _apply(obj, CASES[case])
    ref, _ = commands.render_image(scene, "reference", SIZE)
    assert np.isfinite(ref).all()
    if case == "removes_everything":
        assert ref.max() == 0.0          # a black image, no error
    else:
        assert np.abs(ref - full).max() > 0.05, "the clip changes the image"
    # Cycles (3 s a frame here) on the orthographic camera; the perspective cut is the same math
    engines = (("cycles", 16), ("eevee", 1), ("preview", None)) if camera == "ortho" else \
        (("eevee", 1), ("preview", None))
    for engine, samples in engines:
        image, _ = commands.render_image(scene, engine, SIZE, samples)
        assert np.isfinite(image).all(), engine
        rmse = compare(image, ref)["rmse"]
        assert rmse <= BOUND[engine], f"{engine} {case} {camera}: RMSE {rmse:.4f}"


def test_the_cut_follows_the_study_when_it_is_turned(hard_study):  # noqa: F811
    """The clip lives in the study's own frame: turning the object turns the cut with it
    in every renderer (the preview and EEVEE against the reference)."""
    from petct_fusion.addon import commands
    scene, obj = hard_study("pet_partly_outside_ct")
    _apply(obj, CASES["box_and_plane"])
    unturned, _ = commands.render_image(scene, "reference", SIZE)
    obj.rotation_euler[2] += np.radians(25)
    ref, _ = commands.render_image(scene, "reference", SIZE)
    assert np.abs(ref - unturned).max() > 0.05
    for engine, samples in (("eevee", 1), ("preview", None)):
        image, _ = commands.render_image(scene, engine, SIZE, samples)
        assert compare(image, ref)["rmse"] <= BOUND[engine], engine


def test_keyframed_clip_renders_in_eevee_as_the_reference(hard_study):  # noqa: F811
    from petct_fusion.addon import commands
    scene, obj = hard_study("pet_partly_outside_ct")
    p = obj.petct
    p.clip_min = (0.0, 0.0, 0.0)
    p.keyframe_insert("clip_min", index=1, frame=1)
    p.clip_min = (0.0, 0.6, 0.0)
    p.keyframe_insert("clip_min", index=1, frame=11)
    scene.frame_set(6)
    assert p.clip_min[1] == pytest.approx(0.3, abs=0.02)
    ref, _ = commands.render_image(scene, "reference", SIZE)
    eevee, _ = commands.render_image(scene, "eevee", SIZE, 1)
    assert compare(eevee, ref)["rmse"] <= BOUND["eevee"]
    scene.frame_set(1)
    start, _ = commands.render_image(scene, "eevee", SIZE, 1)
    assert np.abs(start - eevee).max() > 0.05   # the keyframes reach the render


def test_the_clip_fly_through_renders_with_eevee(hard_study, tmp_path):  # noqa: F811
    from petct_fusion.addon.commands import animate
    scene, _ = hard_study("pet_partly_outside_ct")
    record = animate.animate_scene(scene, "clip", 3, str(tmp_path / "fly"), "eevee", SIZE, 1, mp4=False)
    assert record["rendered"] == 3


def test_the_material_holds_the_clip_group_only_where_a_cut_can_show(hard_study):  # noqa: F811
    """No cut, no Clip group (Cycles evaluates every node of the shader 33 million times a
    frame); setting a cut brings the group in, from a property edit or, where the value came
    without an update (written by a script as an ID property or an fcurve), before the render."""
    from petct_fusion.addon import commands
    from petct_fusion.nodes.material import build_study_material, material_is_intact
    scene, obj = hard_study("pet_partly_outside_ct")
    p = obj.petct
    clip_group = lambda: obj.data.materials[0].node_tree.nodes.get("Clip")  # noqa: E731
    assert clip_group() is None and material_is_intact(obj)
    p.use_clip_plane = True
    assert clip_group() is not None and material_is_intact(obj)
    p.use_clip_plane = False
    build_study_material(obj)
    assert clip_group() is None
    p["clip_min"] = (0.0, 0.6, 0.0)        # no update: the material does not know yet
    assert clip_group() is None and not material_is_intact(obj)
    ref, _ = commands.render_image(scene, "reference", SIZE)
    eevee, _ = commands.render_image(scene, "eevee", SIZE, 1)
    assert clip_group() is not None
    assert compare(eevee, ref)["rmse"] <= BOUND["eevee"]
    p["clip_min"] = (0.0, 0.0, 0.0)
    p.keyframe_insert("fusion_ratio", frame=1)   # animated: a keyframed cut may lie ahead
    build_study_material(obj)
    assert clip_group() is not None
