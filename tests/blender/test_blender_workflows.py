"""Blender's own workflows around a study, as far as the bpy module shows them (the
application's tests drive them by keys and menus: tests/app/test_workflows.py): the engine
"auto", F12's settings kept in step with the data, the extension's renders leaving the scene
as they found it, studies that must not be fused, a whole folder imported, and the bounded
search of a folder."""
import os
import shutil

import numpy as np
import pytest

from conftest import import_phantom, shared_data_path


@pytest.fixture(scope="module")
def phantom_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "workflows", 4, 8)[0]


# ------------------------------------------------------------------ the engine "auto"

def test_auto_is_cycles_where_it_renders_volumes_else_eevee(blender, monkeypatch):
    from petct_fusion.addon.host import engines
    monkeypatch.setitem(engines._renders_volumes, "cycles", True)
    assert engines.resolve("auto") == ("cycles", "engine auto: cycles")
    monkeypatch.setitem(engines._renders_volumes, "cycles", False)
    engine, note = engines.resolve("auto")
    assert engine == "eevee" and "renders no volume grids" in note
    assert engines.resolve("preview") == ("preview", None)


def test_one_engine_table_feeds_every_choice(blender):
    from petct_fusion.addon import batch
    from petct_fusion.addon import cli
    from petct_fusion.addon.core import engines
    parser = cli.build_parser()
    render = next(a for a in parser._subparsers._group_actions[0].choices["render"]._actions
                  if a.dest == "engine")
    assert tuple(render.choices) == engines.choices() and render.default == engines.AUTO
    assert batch.parse_outputs("still:auto;turntable:2:eevee") == [("still", "auto", 0), ("turntable", "eevee", 2)]


# ------------------------------------------------------------------ F12's settings from the data

def test_blender_s_own_render_settings_follow_the_study_camera_and_cut(phantom_blend):
    """What F12 renders with is what `render --engine eevee` sets up: the depth range follows
    the camera and a cut at once (the depsgraph handler), with nothing else touched."""
    import bpy
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import render_settings, study
    scene = commands.open_blend(phantom_blend)
    obj = study.find_study(scene)
    bpy.context.view_layer.update()
    wanted = render_settings.volume_settings(scene)["eevee"]
    for key, value in wanted.items():
        assert getattr(scene.eevee, key) == pytest.approx(value), key
    before = scene.eevee.volumetric_start
    scene.camera.location.y -= 0.05                   # the camera steps back 5 cm
    bpy.context.view_layer.update()
    assert scene.eevee.volumetric_start == pytest.approx(before + 0.05, abs=0.02)
    obj.petct.clip_min = (0.0, 0.5, 0.0)              # the front half cut away
    bpy.context.view_layer.update()
    assert scene.eevee.volumetric_start > before + 0.05
    assert scene.eevee.taa_render_samples == 64        # the user's samples stay the user's
    scene.petct_render_from_data = False               # the switch: the user's own settings
    scene.eevee.volumetric_tile_size = "8"
    bpy.context.view_layer.update()
    assert scene.eevee.volumetric_tile_size == "8"


# ------------------------------------------------------------------ the scene as it was

def _user_settings(scene):
    """A scene set up as a user leaves it: not what the extension's renders use."""
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = 640, 360, 50
    r.filepath = "//my_renders/"
    r.image_settings.file_format = "PNG"
    r.film_transparent = True
    scene.eevee.taa_render_samples = 32
    if hasattr(scene, "cycles"):
        scene.cycles.samples, scene.cycles.pixel_filter_type = 96, "BLACKMAN_HARRIS"
    scene.view_settings.view_transform = "Standard"
    scene.frame_start, scene.frame_end, scene.frame_current = 3, 40, 7


@pytest.mark.parametrize("engine", ["reference", "preview", "eevee", "cycles"])
def test_a_still_leaves_every_scene_setting_as_it_was(phantom_blend, engine):
    from petct_fusion.addon import commands
    from petct_fusion.addon.host import engines
    from petct_fusion.addon.scene import render_settings
    if not engines.renders_volumes(engine if engine == "cycles" else "eevee"):
        pytest.skip("this Blender's Cycles renders no volume grids")
    scene = commands.open_blend(phantom_blend)
    _user_settings(scene)
    before = render_settings.snapshot(scene)
    commands.render_image(scene, engine, (16, 12), 2)
    assert render_settings.snapshot(scene) == before


@pytest.mark.parametrize("kind", ["turntable", "tf-sweep", "fusion-sweep", "clip"])
def test_an_animation_leaves_every_scene_setting_as_it_was(phantom_blend, kind, tmp_path):
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import render_settings
    scene = commands.open_blend(phantom_blend)
    _user_settings(scene)
    before = render_settings.snapshot(scene)
    animate.animate_scene(scene, kind, 2, str(tmp_path / kind), "eevee", (16, 16), 1, mp4=kind == "turntable")
    assert render_settings.snapshot(scene) == before


def test_a_render_that_fails_leaves_the_scene_as_it_was(phantom_blend, monkeypatch):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import render_settings
    from petct_fusion.addon.core.errors import InputError
    scene = commands.open_blend(phantom_blend)
    _user_settings(scene)
    before = render_settings.snapshot(scene)

    def broken(*_a, **_k):
        raise InputError("the engine failed")
    monkeypatch.setattr(commands.rendering, "check_not_empty", broken)   # where render_frame finds it
    with pytest.raises(InputError):
        commands.render_image(scene, "eevee", (12, 12), 1)
    assert render_settings.snapshot(scene) == before


# ------------------------------------------------------------------ studies that must not be fused

def _retag(folder, tmp_path, name, **tags):
    import pydicom
    out = tmp_path / name
    out.mkdir()
    for f in sorted(os.listdir(folder)):
        ds = pydicom.dcmread(os.path.join(folder, f))
        for k, v in tags.items():
            setattr(ds, k, v)
        ds.save_as(str(out / f))
    return str(out)


@pytest.mark.parametrize("tags, why", [({"FrameOfReferenceUID": "1.2.826.0.1.3680043.2.1143.999"},
                                        "not in the CT's frame of reference"),
                                       ({"PatientID": "SOMEONE-ELSE"}, "of another patient")])
def test_a_pet_of_another_frame_or_patient_is_refused_unless_fused_anyway(blender, tmp_path, tags, why):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core.errors import InputError
    root = shared_data_path("ibsi_sts001_petct_mr", "dicom")
    pet = _retag(os.path.join(root, "PET", "image"), tmp_path, "pet", **tags)
    blend = str(tmp_path / "s.blend")
    with pytest.raises(InputError) as e:
        commands.import_study(os.path.join(root, "CT", "image"), pet, blend, log=lambda m: None)
    assert why in str(e.value) and "--fuse-anyway" in str(e.value) and "SOMEONE" not in str(e.value)
    assert not os.path.exists(blend)
    record = commands.import_study(os.path.join(root, "CT", "image"), pet, blend, log=lambda m: None,
                                   fuse_anyway=True)
    assert why in record["warnings"][0]
    scene = commands.open_blend(blend)
    assert why in study.find_study(scene).petct.warning     # shown for as long as the study exists
    with open(study.vdb_path_for(blend), "rb") as f:         # no patient data, not even its hash
        assert b"_patient" not in f.read()


# ------------------------------------------------------------------ a whole folder

def test_a_folder_brings_its_ct_pet_mr_and_segmentations(blender, tmp_path):
    from petct_fusion.addon import commands
    root = shared_data_path("ibsi_sts001_petct_mr", "dicom")
    sources, segs, notes = commands.folder_sources(root)
    assert set(sources) == {"ct", "pet", "mr"} and len(segs) == 3
    assert "searched 180 file(s)" in notes[0] and "3 segmentation(s)" in notes[0]
    record = commands.import_folder(root, str(tmp_path / "f.blend"), log=lambda m: None)
    assert set(record["grids"]) == {"ct", "pet", "mr"} and len(record["segments"]) == 3


def test_the_search_of_a_folder_is_bounded_and_says_how_far_it_went(tmp_path):
    from petct_fusion.addon.core import dicom_read, limits
    from petct_fusion.addon.core.errors import InputError
    src = shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "image")
    home = tmp_path / "home"
    shutil.copytree(src, home / "study" / "ct")
    shutil.copytree(src, home / ".local" / "lib" / "site-packages" / "testdata")    # hidden: never entered
    deep = home / "a" / "b" / "c" / "d" / "e" / "f" / "g" / "h" / "i"
    shutil.copytree(src, deep)                                                      # below the depth limit
    scan = dicom_read.scan_folder(str(home))
    assert len(scan.series) == 1 and len(scan.series[0].paths) == 59 and scan.hidden == 1
    assert scan.stopped is None
    small = limits.WalkLimits(files=10)
    scan = dicom_read.scan_folder(str(home), small)
    assert scan.stopped == "10 files" and "stopped at the limit of 10 files" in scan.summary()
    with pytest.raises(InputError, match="choose the folder of the study itself"):
        scan.require_complete()


@pytest.mark.parametrize("content, what", [(b"\x89PNG\r\n\x1a\n" + bytes(64), "is a PNG image"),
                                           (b"%PDF-1.7\n" + bytes(64), "is a PDF document"),
                                           (b"", "is empty")])
def test_a_file_that_is_no_volume_is_named_for_what_it_is(tmp_path, content, what):
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    path = tmp_path / "picture.png"
    path.write_bytes(content)
    with pytest.raises(InputError) as e:
        loaders.load_volume(str(path), "ct")
    assert str(e.value) == f"picture.png {what}, not a DICOM, NIfTI, NRRD or TIFF volume"


def test_an_empty_folder_says_so(tmp_path):
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    with pytest.raises(InputError, match="holds no files"):
        loaders.load_volume(str(tmp_path), "ct")


# ------------------------------------------------------------------ the camera on the study

def test_frame_camera_fits_the_study_into_the_frame_keeping_the_direction(phantom_blend):
    import bpy
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(phantom_blend)
    cam = scene.camera
    scene.render.resolution_x, scene.render.resolution_y = 64, 48

    def spread():
        """How much of the image's width or height what the study shows spans (0 to 1)."""
        image, _ = commands.render_image(scene, "reference", (32, 24))
        rows, cols = np.nonzero(image.max(axis=2) > 0.01)
        return 0.0 if not len(rows) else max((np.ptp(cols) + 1) / 32, (np.ptp(rows) + 1) / 24)
    cam.location = (3.0, -7.0, 5.0)           # far away, as the default scene's camera stands
    cam.data.clip_start, cam.data.clip_end = 0.1, 100.0
    bpy.context.view_layer.update()
    far = spread()
    direction = np.array(cam.matrix_world)[:3, 2].copy()
    study.frame_camera(scene)
    bpy.context.view_layer.update()
    assert np.allclose(np.array(cam.matrix_world)[:3, 2], direction)
    # Every corner of the study's box projects inside the image, and some touch its edges.
    lo, hi = study.studies_box(scene)
    to_cam = np.linalg.inv(np.array(cam.matrix_world))
    corners = np.array([[x, y, z, 1] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    local = (to_cam @ corners.T).T[:, :3]
    tan_w = cam.data.sensor_width / 2 / cam.data.lens
    u = np.abs(local[:, 0] / -local[:, 2]) / tan_w
    v = np.abs(local[:, 1] / -local[:, 2]) / (tan_w * 48 / 64)
    assert max(u.max(), v.max()) <= 1.0 and max(u.max(), v.max()) > 0.9
    assert cam.data.clip_start > 0.01 and cam.data.clip_end < 2.0    # around the study only
    assert far < 0.2 and spread() > 0.5        # the study fills the frame, not a dot (measured 0.56)
