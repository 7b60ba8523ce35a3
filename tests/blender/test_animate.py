"""Animations: frames and MP4, resume after an interruption, keyframes (Blender side)."""
import json
import os

import numpy as np
import pytest

from conftest import import_phantom, run_python
from petct_fusion.addon.core import animation


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "animate", 4, 8)[0]


def test_schedules():
    np.testing.assert_allclose(animation.schedule("turntable", 4), [0, 90, 180, 270])
    np.testing.assert_allclose(animation.schedule("tf-sweep", 3, -100, 100), [-100, 0, 100])
    np.testing.assert_allclose(animation.schedule("fusion-sweep", 2), [0, 1])
    with pytest.raises(ValueError):
        animation.schedule("spin", 3)
    m = np.eye(4)
    m[:3, 3] = (1.0, 0.0, 0.5)
    turned = animation.orbit(m, (0, 0, 0), 90)
    np.testing.assert_allclose(turned[:3, 3], (0.0, 1.0, 0.5), atol=1e-12)


def test_cli_writes_frames_and_an_mp4_of_the_expected_duration(study_blend, tmp_path):
    out = tmp_path / "sweep"
    proc = run_python(["-m", "petct_fusion", "animate", study_blend, "--kind", "fusion-sweep", "--frames", "6",
                       "--out", str(out), "--engine", "preview", "--size", "32", "32", "--fps", "12"])
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    frames = sorted(n for n in os.listdir(out) if n.startswith("frame_"))
    assert frames == [animation.frame_name(i) for i in range(1, 7)]
    assert record["duration_s"] == pytest.approx(6 / 12, abs=0.02) and os.path.getsize(record["mp4"]) > 0
    assert "100%" in proc.stderr   # progress
    # The frames follow the fusion ratio: the first (CT only) and last (PET only) differ.
    assert open(out / frames[0], "rb").read() != open(out / frames[-1], "rb").read()


def test_an_interrupted_animation_resumes_without_redoing_frames(study_blend, tmp_path):
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    scene = commands.open_blend(study_blend)
    out = str(tmp_path / "turn")

    class Stop(Exception):
        pass

    def stop_after_two(fraction):
        if fraction >= 2 / 5:
            raise Stop()
    with pytest.raises(Stop):
        animate.animate_scene(scene, "turntable", 5, out, "preview", (24, 24), mp4=False, progress=stop_after_two)
    assert sorted(os.listdir(out)) == ["animation.json", "frame_0001.png", "frame_0002.png"]
    first = {n: os.path.getmtime(os.path.join(out, n)) for n in ("frame_0001.png", "frame_0002.png")}
    camera = np.array(scene.camera.matrix_world)
    record = animate.animate_scene(scene, "turntable", 5, out, "preview", (24, 24), mp4=False)
    assert record["rendered"] == 3 and record["resumed_from"] == 2
    assert all(os.path.getmtime(os.path.join(out, n)) == t for n, t in first.items())
    assert len([n for n in os.listdir(out) if n.startswith("frame_")]) == 5
    np.testing.assert_allclose(np.array(scene.camera.matrix_world), camera)   # restored
    with pytest.raises(Exception, match="another animation"):
        animate.animate_scene(scene, "turntable", 7, out, "preview", (24, 24), mp4=False)


def test_a_keyframed_centre_renders_as_the_tf_says(study_blend):
    """Keyframes on the spike centre: frame 2 between keys at frames 1 and 3 renders as the
    midpoint centre set by hand, and differs from frames 1 and 3."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core.imageio import compare
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    ct = obj.petct.ct
    for frame, centre in ((1, -100.0), (3, 700.0)):
        ct.centre = centre
        obj.keyframe_insert(data_path="petct.ct.centre", frame=frame)
    images = {}
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        images[frame], _ = commands.render_image(scene, "preview", (32, 32))
    scene.frame_set(2)
    assert ct.centre == pytest.approx(300.0, abs=1.0)   # two keys: Bezier's midpoint is the mean
    obj.animation_data_clear()
    ct.centre = float(ct.centre)
    by_hand, _ = commands.render_image(scene, "preview", (32, 32))
    assert compare(images[2], by_hand)["rmse"] < 1e-6
    assert compare(images[1], images[2])["rmse"] > 1e-3 and compare(images[3], images[2])["rmse"] > 1e-3


def _volume_preparations(bpy):
    """The renders (numbered from 1 as they start) in which Cycles prepared the study's
    volume: its status named the majorant octree or the loading of a grid."""
    renders, prepared = [0], set()

    def started(*_):
        renders[0] += 1

    def note(stats):
        if stats.split("|")[-1].strip().startswith(("Evaluating density", "Loading ct", "Loading pet")):
            prepared.add(renders[0])
    handlers = ((bpy.app.handlers.render_pre, started), (bpy.app.handlers.render_stats, note))
    for chain, fn in handlers:
        chain.append(fn)
    return prepared, lambda: [chain.remove(fn) for chain, fn in handlers]


def test_a_cycles_turntable_prepares_the_volume_once_and_renders_what_render_renders(blender, study_blend,
                                                                                   tmp_path):
    """Frames after the first keep Cycles' prepared scene (persistent data; nothing between
    frames adds or removes a datablock or re-sets a property); each frame is the still that
    `render` gives for that camera."""
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.host.bundled import read_image_linear
    from petct_fusion.addon.core.imageio import compare, srgb_encode
    scene = commands.open_blend(study_blend)
    from petct_fusion.addon.host import engines
    if not engines.renders_volumes("cycles"):
        pytest.skip("this Blender's Cycles renders no volume grids")
    commands.render_image(scene, "cycles", (16, 16), 1)   # kernels loaded, probe done
    prepared, stop = _volume_preparations(blender)
    try:
        animate.animate_scene(scene, "turntable", 3, str(tmp_path / "turn"), "cycles", (16, 16), 4, mp4=False)
        assert not scene.render.use_persistent_data   # restored
        obj = study.find_study(scene)   # the third of three frames: 240 degrees round
        animate._apply(scene, obj, "turntable", 240.0, "ct", "y", animate._save_state(scene, obj, "ct"))
        still, _ = commands.render_image(scene, "cycles", (16, 16), 4)   # render 4
    finally:
        stop()
    assert prepared == {1, 4}   # the animation's first frame and the still; frames 2 and 3 reuse
    frame = read_image_linear(str(tmp_path / "turn" / animation.frame_name(3)))
    assert compare(frame, srgb_encode(still))["rmse"] < 2.0 / 255



def test_the_panel_s_animation_takes_the_scene_s_size_and_shows_each_kind_s_fields(study_blend, tmp_path):
    """Render Animation renders at the scene's resolution times its percentage (640x360 at
    20%: 128x72), or at the size given; its dialog shows only the chosen kind's fields."""
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands
    import struct
    from petct_fusion.operators.animate import KIND_FIELDS, PETCT_OT_animate
    scene = commands.open_blend(study_blend)
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 640, 360, 20
    bpy.context.view_layer.objects.active = next(o for o in scene.objects if o.type == "VOLUME")
    out = tmp_path / "frames"
    assert bpy.ops.petct.animate(kind="turntable", frames=1, engine="preview", directory=str(out)) == {"FINISHED"}
    with open(out / "frame_0001.png", "rb") as f:
        width, height = struct.unpack(">II", f.read(24)[16:24])     # the PNG's IHDR
    assert (width, height) == (128, 72)
    drawn = {}
    for kind in KIND_FIELDS:
        calls = []

        class Layout:
            def __getattr__(self, name):
                def record(*a, **kw):
                    calls.append((name, a))
                    return self
                return record

            def __setattr__(self, name, value):
                pass
        op = type("Op", (), {"layout": Layout(), "kind": kind, "engine": "preview", "use_scene_size": True})()
        PETCT_OT_animate.draw(op, bpy.context)
        drawn[kind] = {a[1] for name, a in calls if name == "prop" and len(a) > 1}
    assert {"start", "end", "modality"} <= drawn["tf-sweep"]
    assert not {"start", "end", "modality", "axis"} & drawn["turntable"]
    assert "axis" in drawn["clip"] and "start" not in drawn["fusion-sweep"]


def test_the_mip_cine_turns_about_the_long_axis_from_the_anterior_view(study_blend, tmp_path):
    """The rotating MIP: the PET alone in inverse grey on white, orthographic, frame 1 the anterior
    view (the reference's MIP from animation.projection_orbit's camera), frame 3 the posterior
    view, its mirror image (parallel rays through the same columns, a maximum either way), as
    the two lateral views are each other's; the scene's camera and the study's look are as
    they were afterwards."""
    pytest.importorskip("bpy")
    import imageio.v3 as iio
    from mathutils import Matrix
    from petct_fusion.addon import commands
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    camera_before = (scene.camera.data.type, np.array(scene.camera.matrix_world))
    look_before = (obj.petct.pet.lut, obj.petct.fusion_ratio, obj.petct.projection)
    size = (40, 32)
    out = tmp_path / "cine"
    record = animate.animate_scene(scene, "mip-cine", 4, str(out), "reference", size, mp4=False)
    assert record["kind"] == "mip-cine" and record["engine"] == "reference"
    frames = [iio.imread(out / animation.frame_name(i))[..., :3].astype(int) for i in range(1, 5)]
    assert np.abs(frames[2] - frames[0][:, ::-1]).max() <= 1
    assert np.abs(frames[3] - frames[1][:, ::-1]).max() <= 1
    assert np.abs(frames[1] - frames[0]).mean() > 1.0          # the side view is not the front view
    assert scene.camera.data.type == camera_before[0]
    np.testing.assert_allclose(np.array(scene.camera.matrix_world), camera_before[1])
    assert (obj.petct.pet.lut, obj.petct.fusion_ratio, obj.petct.projection) == look_before
    # Frame 1 is the anterior MIP itself.
    corners = np.array([obj.matrix_world @ animate._vec(c) for c in obj.bound_box])
    start = animation.projection_orbit(corners.min(axis=0), corners.max(axis=0), *size)
    cam = scene.camera
    cam.data.type, cam.data.ortho_scale = "ORTHO", start["ortho_scale"]
    cam.data.clip_start, cam.data.clip_end = start["clip_start"], start["clip_end"]
    cam.matrix_world = Matrix(start["matrix_world"].tolist())
    obj.petct.fusion_ratio, obj.petct.pet.lut = 1.0, "inverse_grayscale"
    image, _ = commands.render_frame(scene, "reference", size, projection="mip", background=(1.0, 1.0, 1.0))
    commands.write_image(image, str(tmp_path / "anterior.png"))
    assert np.abs(iio.imread(tmp_path / "anterior.png")[..., :3].astype(int) - frames[0]).max() <= 1
    hot = image.mean(axis=-1)
    assert hot.min() < 0.5 < np.median(hot[hot > 0])            # inverse grey: the body light, uptake dark


def test_a_projected_turntable_from_the_command_line_and_cycles_refusing_the_mip_cine(study_blend, tmp_path):
    out = tmp_path / "turn"
    proc = run_python(["-m", "petct_fusion", "animate", study_blend, "--kind", "turntable", "--projection", "mean",
                       "--frames", "2", "--out", str(out), "--size", "24", "24", "--no-mp4"])
    assert proc.returncode == 0, proc.stderr
    assert json.load(open(out / animation.MANIFEST))["projection"] == "mean"
    assert sorted(n for n in os.listdir(out) if n.startswith("frame_")) == [animation.frame_name(i) for i in (1, 2)]
    proc = run_python(["-m", "petct_fusion", "animate", study_blend, "--kind", "mip-cine", "--engine", "cycles",
                       "--frames", "2", "--out", str(tmp_path / "no"), "--size", "24", "24", "--no-mp4"])
    assert proc.returncode != 0 and "the mip projection is drawn by --engine preview or reference only" in proc.stderr
    assert not os.path.exists(tmp_path / "no")
