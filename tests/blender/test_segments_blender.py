"""Segments in Blender: mask grids in the study's VDB, surface meshes by Blender's
own Volume to Mesh, the `import --seg`, `segment` and `stats` commands, and bad input that
leaves the study as it was."""
import csv
import hashlib
import json
import os

import numpy as np
import pytest

from conftest import run_python, shared_data_path

IBSI = "ibsi_sts001_petct_mr"


def digest(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@pytest.fixture(scope="module")
def segmented(blender, tmp_path_factory):
    """The IBSI CT + PET with the CT's RTSTRUCT imported through the user's path, then the
    PET's NIfTI mask added with `segment`."""
    from petct_fusion.addon import commands
    root = shared_data_path(IBSI)
    folder = tmp_path_factory.mktemp("segmented")
    blend = str(folder / "study.blend")
    commands.import_study(os.path.join(root, "dicom", "CT", "image"), os.path.join(root, "dicom", "PET", "image"),
                          blend, log=lambda m: None,
                          seg_paths=[os.path.join(root, "dicom", "CT", "mask", "RS.dcm")])
    commands.segment_study(blend, [os.path.join(root, "nifti", "PET_mask.nii.gz")], log=lambda m: None)
    return blend, root


def surface(bpy, mesh_obj):
    """World-space triangles of the evaluated surface."""
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh_obj.evaluated_get(dg)
    mesh = ev.to_mesh()
    mesh.calc_loop_triangles()
    m = np.array(ev.matrix_world)
    co = np.array([v.co[:] for v in mesh.vertices])
    co = co @ m[:3, :3].T + m[:3, 3]
    tris = co[np.array([t.vertices[:] for t in mesh.loop_triangles])]
    ev.to_mesh_clear()
    return tris


def enclosed_ml(tris):
    return abs(np.einsum("ij,ij->i", tris[:, 0], np.cross(tris[:, 1], tris[:, 2])).sum()) / 6 * 1e6


def test_segments_become_grids_items_and_surfaces(segmented, blender):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import segmentation, study
    from petct_fusion.addon.core import segments
    blend, _ = segmented
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    items = obj.petct.segments
    assert [(i.name, i.grid, i.source) for i in items] == [("GTV_Mass_CT", "seg_1", "RTSTRUCT"),
                                                           ("PET_mask", "seg_2", "label map")]
    grids = segmentation.patient_grids(obj)
    assert {"ct", "pet", "seg_1", "seg_2"} <= set(grids)
    obj.data.grids.load()
    blender.context.view_layer.update()
    for item in items:
        mask = grids[item.grid]
        tris = surface(blender, item.mesh)
        assert len(tris) > 500
        # The smoothed surface encloses the mask's volume (within 3%) around its centroid.
        assert enclosed_ml(tris) == pytest.approx(item.volume_ml, rel=0.03)
        centre_mm = tris.reshape(-1, 3).mean(axis=0) * 1e3
        assert np.linalg.norm(centre_mm - segments.centroid_mm(mask)) < 3.0
        assert item.mesh.parent is obj and item.mesh.data.materials[0] is not None


def test_show_colour_and_opacity_reach_the_surface(segmented, blender):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(segmented[0])
    item = study.find_study(scene).petct.segments[0]
    item.colour = (0.9, 0.1, 0.3)
    item.opacity = 0.4
    item.show = False
    bsdf = next(n for n in item.mesh.data.materials[0].node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    assert tuple(bsdf.inputs["Base Color"].default_value)[:3] == pytest.approx((0.9, 0.1, 0.3))
    assert bsdf.inputs["Alpha"].default_value == pytest.approx(0.4)
    assert item.mesh.hide_render and item.mesh.hide_viewport


def test_the_clip_cuts_the_surfaces_where_it_cuts_the_volume(segmented, blender):
    """The study's box clip through the GTV's middle: what is left of its surface is what
    core/clipping keeps (every vertex), less than the whole; clearing the cut gives it back;
    a clip plane cuts it too."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(segmented[0])
    obj = study.find_study(scene)
    obj.data.grids.load()
    mesh_obj = obj.petct.segments[0].mesh
    blender.context.view_layer.update()
    whole = surface(blender, mesh_obj)
    from petct_fusion.addon.core.clipping import object_box
    m = np.linalg.inv(np.array(obj.matrix_world))
    centre = m[:3, :3] @ whole.reshape(-1, 3).mean(axis=0) + m[:3, 3]      # in the study's object space
    lo, hi = object_box(obj.petct.index_maps())
    obj.petct.clip_max[0] = float((centre[0] - lo[0]) / (hi[0] - lo[0]))    # the half beyond its centre goes
    blender.context.view_layer.update()
    cut = surface(blender, mesh_obj)
    clip = study.clip_of(obj)
    assert 0.2 * len(whole) < len(cut) < 0.8 * len(whole)
    assert clip.keep_world(cut.reshape(-1, 3)).all()
    obj.petct.clip_max[0] = 1.0
    obj.petct.use_clip_plane = True
    obj.petct.clip_plane_normal = (0.0, 0.0, 1.0)
    blender.context.view_layer.update()
    plane_cut = surface(blender, mesh_obj)
    assert len(plane_cut) < len(whole) and study.clip_of(obj).keep_world(plane_cut.reshape(-1, 3)).all()
    obj.petct.use_clip_plane = False
    blender.context.view_layer.update()
    assert len(surface(blender, mesh_obj)) == len(whole)


def test_clip_handles_sit_on_the_faces_and_move_them(segmented, blender):
    """Each handle's arrow starts at the kept box's face (its base plus its offset) and
    setting its offset moves that face, never past the opposite one."""
    from petct_fusion.addon.ui import clip_gizmo
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(segmented[0])
    obj = study.find_study(scene)
    obj.petct.clip_min = (0.1, 0.2, 0.0)
    obj.petct.clip_max = (0.9, 1.0, 0.5)
    clip = study.clip_of(obj)
    world_lo = clip.object_to_world[:3, :3] @ clip.box_lo + clip.object_to_world[:3, 3]
    world_hi = clip.object_to_world[:3, :3] @ clip.box_hi + clip.object_to_world[:3, 3]
    for axis, side, base, direction, extent in clip_gizmo.handle_frames(obj):
        get = clip_gizmo._getter(obj.name, axis, side)
        face = base + direction * get()
        expected = (world_hi if side == "max" else world_lo)[axis]
        assert face[axis] == pytest.approx(expected, abs=1e-6), (axis, side)   # float32 fractions
    clip_gizmo._setter(obj.name, 2, "max")(0.25 * clip_gizmo._frame(obj, 2, "max")[4])
    assert obj.petct.clip_max[2] == pytest.approx(0.25)
    clip_gizmo._setter(obj.name, 0, "min")(0.0)               # dragged past the max face: stops short
    assert obj.petct.clip_min[0] == pytest.approx(0.9 - clip_gizmo.MIN_GAP)


def test_stats_command_writes_json_and_csv(segmented, tmp_path):
    blend, _ = segmented
    out_json = tmp_path / "stats.json"
    r = run_python(["-m", "petct_fusion", "stats", blend, "--out", str(out_json)])
    assert r.returncode == 0, r.stderr
    record = json.loads(r.stdout)
    by_name = {s["segment"]: s for s in record["segments"]}
    assert set(by_name) == {"GTV_Mass_CT", "PET_mask"}
    gtv = by_name["PET_mask"]
    # The PET as stored (DICOM int16 with a slope, SUVbw from its Units GML); SUVmax of the GTV.
    assert gtv["suv_max"] == pytest.approx(7.9107, abs=2e-3)
    assert gtv["pet_voxels"] == 5095 and gtv["suv_rule"].startswith("Units GML")
    assert gtv["suv_peak"] <= gtv["suv_max"]
    assert 2.5 * gtv["mtv_abs_ml"] <= gtv["tlg_abs"] <= gtv["suv_max"] * gtv["mtv_abs_ml"]
    assert json.loads(out_json.read_text())["segments"] == record["segments"]
    out_csv = tmp_path / "gtv.csv"
    r = run_python(["-m", "petct_fusion", "stats", blend, "--segment", "GTV_Mass_CT", "--mtv-suv", "3",
                    "--out", str(out_csv)])
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(out_csv.open()))
    assert [row["segment"] for row in rows] == ["GTV_Mass_CT"]
    assert float(rows[0]["mtv_abs_threshold_suv"]) == 3.0
    r = run_python(["-m", "petct_fusion", "stats", blend, "--segment", "nope"])
    assert r.returncode == 1 and "no segment named nope" in r.stderr


@pytest.mark.parametrize("case", ["frame", "not_a_seg", "outside"])
def test_bad_segmentation_leaves_the_study_untouched(segmented, tmp_path, case):
    """A wrong frame of reference, a file that is no segmentation, labels outside the image:
    one clear line, exit 1, the .blend and its VDB byte for byte as they were, nothing added."""
    import nibabel as nib
    import pydicom
    blend, root = segmented
    folder = os.path.dirname(blend)

    def state():
        return {name: digest(os.path.join(folder, name)) for name in sorted(os.listdir(folder))}
    before = state()
    if case == "frame":
        ds = pydicom.dcmread(os.path.join(root, "dicom", "CT", "mask", "RS.dcm"))
        ds.ReferencedFrameOfReferenceSequence[0].FrameOfReferenceUID = "1.2.3.4.5"
        bad = str(tmp_path / "rs.dcm")
        ds.save_as(bad)
        expect = "FrameOfReferenceUID"
    elif case == "not_a_seg":
        bad = os.path.join(root, "dicom", "CT", "image", sorted(os.listdir(os.path.join(root, "dicom", "CT", "image")))[0])
        expect = "not RTSTRUCT or SEG"
    else:
        far = np.eye(4)
        far[:3, 3] = 4000.0
        bad = str(tmp_path / "far.nii.gz")
        nib.save(nib.Nifti1Image(np.ones((3, 3, 3), np.uint8), far), bad)
        expect = "outside the image"
    r = run_python(["-m", "petct_fusion", "segment", blend, "--add", bad])
    assert r.returncode == 1 and expect in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert state() == before


@pytest.mark.parametrize("engine", ["eevee", "cycles"])
def test_engines_show_the_surface_in_its_colour(segmented, blender, engine):
    """The surface composites with the fused volume in EEVEE and Cycles: with it shown, the
    GTV's pixels turn to its colour; hidden, the image is the volume's alone."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(segmented[0])
    obj = study.find_study(scene)
    for item in obj.petct.segments:
        item.show = False
    samples = 4 if engine == "eevee" else 16
    hidden, _ = commands.render_image(scene, engine, (64, 64), samples)
    item = obj.petct.segments[0]
    item.show, item.colour = True, (0.0, 1.0, 0.0)
    shown, _ = commands.render_image(scene, engine, (64, 64), samples)
    changed = np.abs(shown - hidden).sum(axis=2) > 0.05
    assert changed.mean() > 0.02
    # Where the surface shows, green rises (its own glow: the study's world is black) under
    # the uptake in front of it, which stays (the surface sits inside the volume, not on it).
    rise = shown[changed] - hidden[changed]
    assert rise[:, 1].mean() > 0.03 and (rise[:, 1] > 0).mean() > 0.5
    assert shown[changed][:, 0].mean() > 0.1


def test_the_operator_adds_what_the_command_adds(segmented, blender, tmp_path):
    """petct.add_segmentation (the panel's button) and `segment --add` give the same segment:
    name, mask voxels, volume, and measurements stored for the panel."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import segmentation, study
    blend, root = segmented
    path = os.path.join(root, "dicom", "PET", "mask", "RS.dcm")
    import shutil
    work = tmp_path / "op"
    shutil.copytree(os.path.dirname(blend), work)
    scene = commands.open_blend(str(work / os.path.basename(blend)))
    obj = study.find_study(scene)
    blender.context.view_layer.objects.active = obj
    assert blender.ops.petct.add_segmentation(filepath=path) == {"FINISHED"}
    by_operator = obj.petct.segments[-1]
    grid_op = segmentation.patient_grids(obj)[by_operator.grid]
    assert json.loads(by_operator.measurements)["segment"] == "GTV_Mass_PET"
    operator_item = (by_operator.name, by_operator.volume_ml)
    record = commands.segment_study(blend, [path], out_blend=str(tmp_path / "cli.blend"), log=lambda m: None)
    scene = commands.open_blend(record["blend"])
    obj = study.find_study(scene)
    by_command = obj.petct.segments[-1]
    grid_cli = segmentation.patient_grids(obj)[by_command.grid]
    assert operator_item == (by_command.name, by_command.volume_ml)
    assert np.array_equal(grid_op.values, grid_cli.values) and np.allclose(grid_op.affine, grid_cli.affine)


def test_probe_command_reads_the_gtv_under_the_centre(segmented, blender):
    """`probe --pixel` at the image centre: the ray's SUV maximum lies in both GTV masks, and the
    same ray probed through ProbeScene (what the viewport probe calls) gives the same numbers."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import segmentation, study
    blend, _ = segmented
    r = run_python(["-m", "petct_fusion", "probe", blend, "--pixel", "32", "32", "--size", "64", "64"])
    assert r.returncode == 0, r.stderr
    record = json.loads(r.stdout)
    assert record["hit"] and set(record["max_suv"]["segments"]) == {"GTV_Mass_CT", "PET_mask"}
    assert 2.0 < record["max_suv"]["suv"] <= 7.92
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    blender.context.view_layer.update()
    cam = study.camera_model(scene, size=(64, 64))
    origins, dirs, near, far = cam.rays()
    n = 32 * 64 + 32
    again = segmentation.ProbeScene(obj).ray(origins[n], dirs[n], near[n], far[n])
    assert again["max_suv"] == record["max_suv"] and again["first_visible"] == record["first_visible"]
    assert "SUVbw" in segmentation.probe_text(again) and "HU" in segmentation.probe_text(again)


def test_a_sphere_voi_from_the_command_and_at_the_cursor(segmented, blender, tmp_path):
    """`segment --sphere` (patient mm) and the panel's Sphere VOI at Cursor give the same VOI
    on the PET lattice when the cursor sits at that point."""
    import shutil
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import segmentation, study
    blend, _ = segmented
    centre = (70.0, 12.0, -791.0)
    record = commands.segment_study(blend, [], out_blend=str(tmp_path / "sphere.blend"), log=lambda m: None,
                                    shapes=[("sphere", (*centre, 15.0))])
    (added,) = record["segments"]
    assert added["volume_ml"] == pytest.approx(4 / 3 * np.pi * 15 ** 3 / 1e3, rel=0.1)    # 4.7 mm PET voxels
    # A second sphere keeps the first: it is "sphere 2", in a grid of its own.
    again = commands.segment_study(record["blend"], [], log=lambda m: None, shapes=[("sphere", (*centre, 10.0))])
    assert [s["name"] for s in again["segments"]] == ["sphere 2"] and again["segments"][0]["grid"] != added["grid"]
    names = [s["segment"] for s in commands.stats_file(record["blend"])["segments"]]
    assert names.count("sphere 1") == 1 and names.count("sphere 2") == 1
    stats = commands.stats_file(record["blend"], names=[added["name"]])["segments"][0]
    assert stats["pet_voxels"] > 100 and stats["suv_max"] > 2.0
    work = tmp_path / "cursor"
    shutil.copytree(os.path.dirname(blend), work)
    scene = commands.open_blend(str(work / os.path.basename(blend)))
    obj = study.find_study(scene)
    blender.context.view_layer.objects.active = obj
    world = np.array(obj.matrix_world) @ np.array([*centre, 1.0])
    scene.cursor.location = world[:3]
    assert blender.ops.petct.add_sphere_voi(radius_mm=15.0) == {"FINISHED"}
    item = obj.petct.segments[-1]
    assert item.volume_ml == pytest.approx(added["volume_ml"], rel=1e-6)
    assert json.loads(item.measurements)["suv_max"] == pytest.approx(stats["suv_max"], rel=1e-6)
    from petct_fusion.addon.core import segments
    assert np.linalg.norm(segments.centroid_mm(segmentation.patient_grids(obj)[item.grid]) - centre) < 1.0


def test_the_clip_plane_handle_sits_on_the_plane_and_moves_it(segmented, blender):
    from petct_fusion.addon.ui import clip_gizmo
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(segmented[0])
    obj = study.find_study(scene)
    assert clip_gizmo.plane_frame(obj) is None                 # no plane: no handle
    obj.petct.use_clip_plane = True
    obj.petct.clip_plane_normal = (1.0, 1.0, 0.0)
    obj.petct.clip_plane_offset = 0.25
    base, direction, half = clip_gizmo.plane_frame(obj)
    start = base + direction * clip_gizmo._plane_getter(obj.name)()
    clip = study.clip_of(obj)
    m = clip.world_to_object
    on_plane = m[:3, :3] @ start + m[:3, 3]
    assert on_plane @ clip.plane[:3] == pytest.approx(clip.plane[3], abs=1e-6)
    clip_gizmo._plane_setter(obj.name)(0.5 * half)             # half way from the base: offset -0.5
    assert obj.petct.clip_plane_offset == pytest.approx(-0.5)
    clip_gizmo._plane_setter(obj.name)(10 * half)               # beyond the box: stops at its edge
    assert obj.petct.clip_plane_offset == pytest.approx(1.0)
