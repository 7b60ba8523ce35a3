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
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    grids = vdb.read_vdb(record["vdb"])
    assert {"ct", "pet", "ct_fl", "ct_fh"} <= set(grids)
    fl, fh = grids["ct_fl"].values, grids["ct_fh"].values
    assert np.all(fl <= fh + 1e-3) and np.allclose(grids["ct_fl"].affine, grids["ct"].affine)
    scene = commands.open_blend(str(out))
    obj = study.find_study(scene)
    assert json.loads(obj.petct.lh_record)["method"] == "region"
    # The original study is untouched and still renders the same way.
    assert set(vdb.read_vdb(study.vdb_path_for(study_blend))) == {"ct", "pet"}
    image, _ = commands.render_image(scene, "preview", (32, 32))
    assert np.isfinite(image).all()


def test_classify_rejects_bad_arguments(study_blend):
    proc = run_python(["-m", "petct_fusion", "classify", study_blend, "--method", "magic"])
    assert proc.returncode != 0 and "magic" in proc.stderr
    proc = run_python(["-m", "petct_fusion", "classify", study_blend, "--depth-groups", "0"])
    assert proc.returncode != 0 and "depth-groups" in proc.stderr


def test_operator_classifies_in_place_and_shows_the_histogram(study_blend):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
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
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(study_blend)
    obj = study.find_study(scene)
    path = obj.data.filepath
    os.rename(bpy.path.abspath(path), bpy.path.abspath(path) + ".away")
    try:
        # Background mode turns the operator's error report into an exception.
        with bpy.context.temp_override(active_object=obj, object=obj), \
                pytest.raises(RuntimeError, match="VDB file is missing"):
            bpy.ops.petct.classify_lh()
        assert obj.data.filepath == path and not obj.petct.classified()
    finally:
        os.rename(bpy.path.abspath(path) + ".away", bpy.path.abspath(path))


@pytest.fixture(scope="module")
def classified(study_blend, tmp_path_factory):
    """The phantom study classified (gradient criterion), CT only in the fusion."""
    from petct_fusion.addon import commands
    out = str(tmp_path_factory.mktemp("classified") / "lh.blend")
    commands.classify_study(study_blend, out, method="gradient")
    return out


def _open_ct_only(blend):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    obj.petct.fusion_ratio = 0.0
    return scene, obj


def test_classified_study_renders_its_regions_alike_in_every_renderer(classified):
    """The LH regions through the LH Region node group (Cycles, EEVEE), the preview shader's
    LH variant and the reference, on the same camera."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.core.imageio import compare
    scene, obj = _open_ct_only(classified)
    p = obj.petct
    assert p.lh_enabled and p.lh_modality == "ct" and 0 < len(p.lh_regions) <= 8
    assert any(r.kind == "boundary" and r.opacity > 0 for r in p.lh_regions)
    ref, _ = commands.render_image(scene, "reference", (48, 48))
    assert ref.max() > 0.2
    # Measured: 0.025, 0.033-0.038, 0.022 (Cycles was 0.056 while it drew pixel areas against
    # the reference's pixel centres: the regions' edges are sharp).
    for engine, samples, bound in (("preview", None, 0.035), ("eevee", 1, 0.05), ("cycles", 32, 0.035)):
        image, _ = commands.render_image(scene, engine, (48, 48), samples)
        rmse = compare(image, ref)["rmse"]
        assert rmse <= bound, f"{engine}: RMSE {rmse:.4f}"
    p.lh_enabled = False
    spike_only, _ = commands.render_image(scene, "reference", (48, 48))
    assert compare(spike_only, ref)["rmse"] > 0.05


def test_region_edits_reach_the_node_inputs_and_the_preview(classified):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands
    scene, obj = _open_ct_only(classified)
    p = obj.petct
    mat = obj.data.materials[0]

    def evaluated(name):
        """The node as the renderers see it: drivers are applied to the evaluated copy."""
        return mat.evaluated_get(bpy.context.evaluated_depsgraph_get()).node_tree.nodes[name]
    r = p.lh_regions[1]
    r.opacity, r.fl_lo, r.colour = 0.7, -123.0, (0.1, 0.2, 0.3)
    bpy.context.view_layer.update()
    node = evaluated("CT LH Region")
    assert node.inputs["R2 Opacity"].default_value == pytest.approx(0.7)
    assert node.inputs["R2 FL Low"].default_value == pytest.approx(-123.0)
    assert tuple(node.inputs["R2 Colour"].default_value)[:3] == pytest.approx((0.1, 0.2, 0.3))
    if len(p.lh_regions) < 8:   # unused slots are off
        assert node.inputs[f"R{len(p.lh_regions) + 1} Opacity"].default_value == 0.0
    for enabled in (False, True):   # the switch follows lh_enabled
        p.lh_enabled = enabled
        bpy.context.view_layer.update()
        assert evaluated("Use LH Regions").outputs[0].default_value == float(enabled)
    # The preview follows the same properties: zero every opacity and the study vanishes.
    before, _ = commands.render_image(scene, "preview", (32, 32))
    for region in p.lh_regions:
        region.opacity = 0.0
    after, _ = commands.render_image(scene, "preview", (32, 32))
    assert before.max() > 0.1 and after.max() < 1e-6


def test_region_operators_add_and_remove(classified):
    bpy = pytest.importorskip("bpy")
    scene, obj = _open_ct_only(classified)
    p = obj.petct
    n = len(p.lh_regions)
    with bpy.context.temp_override(active_object=obj, object=obj):
        p.lh_active_region = 0
        assert bpy.ops.petct.lh_region_remove() == {"FINISHED"}
        assert len(p.lh_regions) == n - 1
        assert bpy.ops.petct.lh_region_add() == {"FINISHED"}
        assert len(p.lh_regions) == n
        while len(p.lh_regions) < 8:
            bpy.ops.petct.lh_region_add()
        with pytest.raises(RuntimeError, match="at most 8"):
            bpy.ops.petct.lh_region_add()


def test_state_of_older_files_moves_into_the_property_group(blender, classified):
    """Files saved while the study kept its index maps and classification in ID properties:
    opened, their state lands in PETCT_StudyProps and the ID properties are gone."""
    import json
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(classified)
    obj = study.find_study(scene)
    maps, record = obj.petct.index_maps(), obj.petct.lh_record
    obj["petct_index_from_object"] = maps
    obj["petct_lh"] = record
    obj.petct.grid_maps.clear()
    obj.petct.lh_record = ""
    study.migrate_id_properties(obj)
    assert obj.petct.index_maps() == maps and json.loads(obj.petct.lh_record) == json.loads(record)
    assert "petct_index_from_object" not in obj and "petct_lh" not in obj
    obj.petct.grid_maps.clear()                      # later files: the manifest as a JSON string
    obj.petct.index_maps_json = json.dumps(maps)
    study.migrate_id_properties(obj)
    assert obj.petct.index_maps() == maps and obj.petct.index_maps_json == ""
    assert [m.key for m in obj.petct.grid_maps] == list(maps)    # typed: one entry per image grid
