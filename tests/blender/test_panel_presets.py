"""The user's side in Blender: presets through the preset system, the TF histogram, the
panel's operators and properties."""
import textwrap

import numpy as np
import pytest

from conftest import import_phantom, run_python
from petct_fusion.addon.core import histogram, presets
from petct_fusion.addon.core.transfer import SpikeTF


def test_histogram_image_draws_the_spike_where_the_tf_is():
    values = np.concatenate([np.full(1000, 0.0), np.full(200, 100.0), np.linspace(-50, 150, 500)])
    h = histogram.value_histogram(values, bins=100)
    img = histogram.histogram_image(h, SpikeTF(50.0, 10.0, 10.0, 0.0, 1.0), window=(0.0, 100.0), height=40)
    assert img.shape == (40, 100, 4) and np.isfinite(img).all()
    spike = np.all(np.isclose(img, histogram.SPIKE), axis=2)
    col = int((50.0 - h.lo) / (h.hi - h.lo) * 100)
    assert spike[35:, col - 1:col + 2].any()                 # near full opacity at the centre: top rows
    far = int((120.0 - h.lo) / (h.hi - h.lo) * 100)
    assert spike[0, far] and not spike[20:, far].any()       # zero opacity away from it
    assert np.all(img[:, int((0.0 - h.lo) / (h.hi - h.lo) * 100)][:, 2] > 0)   # a window line
    empty = histogram.value_histogram(np.full(10, np.nan))
    assert np.isfinite(histogram.histogram_image(empty, SpikeTF(0, 1, 1))).all()


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "panel", 4, 8)[0]


def _open(blend):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(blend)
    return scene, study.find_study(scene)


def test_shipped_presets_apply_through_the_operator(study_blend):
    bpy = pytest.importorskip("bpy")
    _, obj = _open(study_blend)
    with bpy.context.temp_override(active_object=obj, object=obj):
        assert bpy.ops.petct.apply_preset(name="ct_bone") == {"FINISHED"}
        assert bpy.ops.petct.apply_preset(name="pet_hot_spots") == {"FINISHED"}
        with pytest.raises(RuntimeError, match="no preset"):
            bpy.ops.petct.apply_preset(name="nonsense")
    assert obj.petct.ct.to_style() == presets.CT_PRESETS["ct_bone"]
    assert obj.petct.pet.to_style() == presets.PET_PRESETS["pet_hot_spots"]
    for menu in ("PETCT_MT_ct_presets", "PETCT_MT_pet_presets"):
        assert hasattr(bpy.types, menu)


def test_user_presets_are_saved_applied_and_removed(study_blend, tmp_path):
    """In a subprocess with its own user scripts folder (BLENDER_USER_SCRIPTS)."""
    script = textwrap.dedent(f"""
        import os, bpy, petct_fusion
        petct_fusion.register()
        from petct_fusion.addon import commands
        from petct_fusion.addon.scene import study
        obj = study.find_study(commands.open_blend({study_blend!r}))
        with bpy.context.temp_override(active_object=obj, object=obj):
            obj.petct.ct.centre, obj.petct.ct.lut = 123.0, "hot"
            assert bpy.ops.petct.ct_preset_add(name="My Vessels") == {{"FINISHED"}}
            folder = bpy.utils.user_resource("SCRIPTS", path="presets/petct_fusion/ct")
            path = os.path.join(folder, "My_Vessels.py")
            assert os.path.isfile(path), os.listdir(folder)
            obj.petct.ct.centre, obj.petct.ct.lut = -5.0, "grayscale"
            assert bpy.ops.script.execute_preset(filepath=path, menu_idname="PETCT_MT_ct_presets") == {{"FINISHED"}}
            assert obj.petct.ct.centre == 123.0 and obj.petct.ct.lut == "hot"
            assert bpy.ops.petct.ct_preset_add(name="My Vessels", remove_active=True) == {{"FINISHED"}}
            assert not os.path.exists(path)
        print("ok")
    """)
    proc = run_python(["-c", script], env={"BLENDER_USER_SCRIPTS": str(tmp_path / "scripts")})
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr[-2000:]


def test_histogram_image_follows_the_spike(study_blend):
    bpy = pytest.importorskip("bpy")
    _, obj = _open(study_blend)
    with bpy.context.temp_override(active_object=obj, object=obj):
        assert bpy.ops.petct.show_histogram(modality="ct") == {"FINISHED"}
    image = bpy.data.images["PETCT CT Histogram"]
    before = np.array(image.pixels[:])
    obj.petct.ct.centre += 400.0     # the update callback redraws the shown image
    after = np.array(image.pixels[:])
    assert before.size == after.size and not np.array_equal(before, after)


def test_every_panel_property_reaches_the_node_inputs_and_the_preview(study_blend):
    """Each TF, LUT window, fusion and unit-distance property: its driver puts the value on
    the evaluated node input, and the preview's parameters carry it."""
    bpy = pytest.importorskip("bpy")
    _, obj = _open(study_blend)
    mat = obj.data.materials[0]
    cases = {"ct": "CT", "pet": "PET"}
    new = {"centre": 77.0, "left_width": 33.0, "right_width": 44.0, "alpha_min": 0.05, "alpha_max": 0.6,
           "window_lo": -11.0, "window_hi": 222.0}
    sockets = {"centre": ("Spike", "Centre"), "left_width": ("Spike", "Left Width"),
               "right_width": ("Spike", "Right Width"), "alpha_min": ("Spike", "Alpha Min"),
               "alpha_max": ("Spike", "Alpha Max"), "window_lo": ("LUT", "Low"), "window_hi": ("LUT", "High")}
    for key, label in cases.items():
        for name, value in new.items():
            setattr(getattr(obj.petct, key), name, value)
    obj.petct.fusion_ratio, obj.petct.unit_distance_mm = 0.3, 2.5
    bpy.context.view_layer.update()
    nodes = mat.evaluated_get(bpy.context.evaluated_depsgraph_get()).node_tree.nodes
    params = obj.petct.to_params()
    for key, label in cases.items():
        style = params.styles[key]
        for name, value in new.items():
            node, sock = sockets[name]
            assert nodes[f"{label} {node}"].inputs[sock].default_value == pytest.approx(value), (key, name)
            got = getattr(style.spike, name) if hasattr(style.spike, name) else getattr(style, name)
            assert got == pytest.approx(value)
    assert nodes["Fusion"].inputs["Ratio"].default_value == pytest.approx(0.3)
    assert nodes["Fusion"].inputs["Unit Distance mm"].default_value == pytest.approx(2.5)
    assert params.ratio == pytest.approx(0.3) and params.unit_distance_mm == pytest.approx(2.5)


def test_panel_draws_for_a_study(study_blend):
    """Every sub-panel's draw runs (no UI in background mode: a stand-in layout records the
    calls; tests/app draws them for real)."""
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon.ui.panel import PANEL_CLASSES
    _, obj = _open(study_blend)
    calls = []

    class Layout:
        def __getattr__(self, name):
            def record(*a, **kw):
                calls.append((name, a, kw))
                return self
            return record
        def __setattr__(self, name, value):
            calls.append(("set", name, value))

    class Context:
        active_object = obj
        scene = bpy.context.scene
        preferences = bpy.context.preferences
        region = None

    for panel in PANEL_CLASSES:
        if issubclass(panel, bpy.types.Panel):
            shown = getattr(panel, "poll", lambda c: True)(Context())
            # the MR panels (and its Spike sub-panel) only for a study with an MR
            assert shown == (not panel.bl_idname.startswith("PETCT_PT_mr"))
            stand_in = type("Panel", (), {"layout": Layout()})()
            if hasattr(panel, "draw_header"):
                panel.draw_header(stand_in, Context())
            panel.draw(stand_in, Context())
    operators = {a[0] for name, a, kw in calls if name == "operator"}
    for op in ("petct.import_study", "petct.show_histogram", "petct.classify_lh", "petct.denoise",
               "petct.render_reference", "petct.animate", "petct.orthogonal_view", "petct.ct_preset_add"):
        assert op in operators, op
