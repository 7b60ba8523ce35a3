"""Node groups: idempotent, versioned, and the same numbers as the core (SPEC 2-5)."""
import numpy as np
import pytest


def test_groups_build_once_and_upgrade_in_place(blender):
    from petct_fusion.nodes import groups
    first = groups.ensure_group("Fusion")
    again = groups.ensure_group("Fusion")
    assert first == again
    names = [ng.name for ng in blender.data.node_groups if ng.name.startswith(groups.PREFIX)]
    assert len(names) == len(set(names))
    spike = groups.ensure_group("Spike TF")
    spike["petct_version"] = 0  # as a file from an older version would carry
    n_nodes = len(spike.nodes)
    spike.nodes.clear()
    upgraded = groups.ensure_group("Spike TF")
    assert upgraded == spike and upgraded["petct_version"] == groups.group_version("Spike TF")
    assert len(upgraded.nodes) == n_nodes
    assert "PETCT Opacity to Extinction" in blender.data.node_groups


def test_a_new_version_of_one_group_rebuilds_that_group_only(blender, monkeypatch):
    from petct_fusion.nodes import groups
    fusion, spike = groups.ensure_group("Fusion"), groups.ensure_group("Spike TF")
    fusion_nodes = [n.name for n in fusion.nodes]
    marker = spike.nodes.new("NodeFrame")   # would vanish in a rebuild
    marker.name = "test marker"
    version, build = groups.GROUPS["Fusion"]
    monkeypatch.setitem(groups.GROUPS, "Fusion", (version + 1, build))
    assert not groups.is_current(fusion) and groups.is_current(spike)
    assert groups.ensure_group("Fusion")["petct_version"] == version + 1
    assert sorted(n.name for n in fusion.nodes) == sorted(fusion_nodes)
    assert groups.ensure_group("Spike TF").nodes.get("test marker") is not None
    spike.nodes.remove(spike.nodes["test marker"])
    monkeypatch.undo()
    fusion["petct_version"] = version   # back as the other tests expect it


def test_every_lut_has_a_group(blender):
    from petct_fusion.addon.core.transfer import LUTS
    from petct_fusion.nodes import groups
    for name, points in LUTS.items():
        ng = groups.ensure_group(f"LUT {name}")
        ramp = next(n for n in ng.nodes if n.bl_idname == "ShaderNodeValToRGB")
        assert len(ramp.color_ramp.elements) == len(points)


def test_presets_are_valid_styles():
    from petct_fusion.addon.core import presets
    from petct_fusion.addon.core.transfer import LUTS
    for name in [*presets.CT_PRESETS, *presets.PET_PRESETS]:
        modality, style = presets.preset(name)
        assert modality in ("ct", "pet") and style.lut in LUTS
        assert style.window_hi > style.window_lo and 0 <= style.spike.alpha_max <= 1
    with pytest.raises(KeyError):
        presets.preset("nope")


def test_slicer_pet_heat_is_linearised_display_colour():
    from petct_fusion.addon.core.imageio import srgb_encode
    from petct_fusion.addon.core.transfer import lut_colour
    rgb = lut_colour([87 / 255.0, 50 / 255.0], "pet_heat", 0, 1)
    np.testing.assert_allclose(srgb_encode(rgb), [[1, 1, 0], [0.7, 0.1, 0]], atol=1e-4)


def test_every_group_is_laid_out_not_piled(blender):
    """A user opening a node group sees its nodes spread out (no two at one place)."""
    from petct_fusion.nodes import groups
    for kind in groups.GROUPS:
        ng = groups.ensure_group(kind)
        places = [tuple(round(v) for v in n.location) for n in ng.nodes]
        assert len(set(places)) == len(places), kind
