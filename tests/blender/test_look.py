"""The study's look from the command line: `look` writes presets, LUTs, windows, the fusion and
the projection into a study (a new .blend gets its own VDB); `render` takes the same flags for
one run and draws what the same settings made in the panel's properties draw; a bad name or
value is one line and changes nothing."""
import json
import os

import numpy as np
import pytest

from conftest import import_phantom, run_python

LOOK = ["--preset", "ct", "ct_bone", "--lut", "pet", "pet_rainbow", "--window", "pet", "0", "8",
        "--fusion-ratio", "0.6", "--projection", "mip"]


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "look", 4, 8)[0]


def _set_by_hand(obj):
    """The same look as LOOK, set as the panel sets it: property by property."""
    from petct_fusion.addon.core import presets
    p = obj.petct
    p.ct.set_style(presets.preset("ct_bone")[1])
    p.pet.lut, p.pet.window_lo, p.pet.window_hi = "pet_rainbow", 0.0, 8.0
    p.fusion_ratio, p.projection = 0.6, "mip"


def test_look_writes_the_study_and_a_new_blend_gets_its_own_vdb(study_blend, tmp_path):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    out = str(tmp_path / "looked.blend")
    proc = run_python(["-m", "petct_fusion", "look", study_blend, *LOOK, "--out", out])
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    assert record["projection"] == "mip" and record["pet"]["lut"] == "pet_rainbow" and record["pet"]["window"] == [0, 8]
    assert os.path.isfile(tmp_path / "looked.vdb")
    obj = study.find_study(commands.open_blend(out))
    assert os.path.samefile(pytest.importorskip("bpy").path.abspath(obj.data.filepath), tmp_path / "looked.vdb")
    p = obj.petct
    assert (p.ct.centre, p.pet.lut, p.fusion_ratio, p.projection) == (641.0, "pet_rainbow", pytest.approx(0.6), "mip")
    original = study.find_study(commands.open_blend(study_blend)).petct
    assert original.projection == "composite" and original.pet.lut != "pet_rainbow"   # the input is as it was


def test_render_takes_the_look_for_one_run_as_the_panel_would_set_it(study_blend, tmp_path):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    out = str(tmp_path / "once.npy")
    proc = run_python(["-m", "petct_fusion", "render", study_blend, *LOOK, "--engine", "preview", "--size", "40", "32",
                       "--out", out])
    assert proc.returncode == 0, proc.stderr
    scene = commands.open_blend(study_blend)
    assert study.find_study(scene).petct.projection == "composite"    # one run: the file is unchanged
    _set_by_hand(study.find_study(scene))
    by_hand, _ = commands.render_image(scene, "preview", (40, 32))
    np.testing.assert_allclose(np.load(out), by_hand, atol=1e-6)


@pytest.mark.parametrize("flags, fragment", [
    (["--preset", "ct", "pet_uptake"], "no CT preset named pet_uptake"),
    (["--lut", "pet", "viridis"], "unknown lookup table viridis"),
    (["--window", "pet", "5", "1"], "LOW must be below HIGH"),
    (["--window", "pet", "low", "1"], "must be numbers"),
    (["--fusion-ratio", "1.5"], "--fusion-ratio must be between 0 and 1"),
    (["--mr-weight", "0.3"], "the study has no MR grid"),
    (["--lut", "xx", "hot"], "xx is no modality"),
])
def test_a_bad_look_is_one_line_and_changes_nothing(study_blend, flags, fragment):
    before = os.path.getmtime(study_blend)
    proc = run_python(["-m", "petct_fusion", "look", study_blend, *flags])
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "vulkan" not in ln.lower()
             and not ln.startswith(("Error: Not freed", "Color management"))]
    assert proc.returncode != 0 and len(lines) == 1 and fragment in lines[0], proc.stderr
    assert os.path.getmtime(study_blend) == before
