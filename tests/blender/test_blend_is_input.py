"""A .blend's contents are input too: a truncated file or another format under a .blend name, and
a study whose values are not numbers, are one line from every command, never an internal error
or a picture of non-numbers."""
import math
import os
import shutil

import pytest

from conftest import import_phantom, run_python


@pytest.fixture(scope="module")
def study_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "blendinput", 4, 8)[0]


def _one_line(proc):
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "vulkan" not in ln.lower()
             and not ln.startswith(("Error: Not freed", "Color management"))]
    assert proc.returncode != 0 and len(lines) == 1 and "internal error" not in lines[0], proc.stderr
    return lines[0]


def test_a_truncated_or_foreign_blend_is_one_line(study_blend, tmp_path):
    cut = tmp_path / "cut.blend"
    data = open(study_blend, "rb").read()
    cut.write_bytes(data[: len(data) // 2])
    png = tmp_path / "picture.blend"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    for path in (cut, png):
        line = _one_line(run_python(["-m", "petct_fusion", "render", str(path), "--out", str(tmp_path / "x.png")]))
        assert "is not a readable .blend" in line or "Blender cannot open" in line


@pytest.mark.parametrize("prop, value, fragment", [
    ("fusion_ratio", math.nan, "fusion ratio is nan"),
    ("pet.alpha_max", math.nan, "PET maximum opacity is nan"),
    ("ct.window_hi", math.nan, "CT window high is nan"),
])
def test_a_study_of_non_numbers_is_refused(study_blend, tmp_path, prop, value, fragment):
    bpy = pytest.importorskip("bpy")
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    folder = tmp_path / "study"
    shutil.copytree(os.path.dirname(study_blend), folder)
    blend = str(folder / os.path.basename(study_blend))
    obj = study.find_study(commands.open_blend(blend))
    owner, _, name = prop.rpartition(".")
    target = getattr(obj.petct, owner) if owner else obj.petct
    setattr(target, name, value)
    if not (getattr(target, name) != getattr(target, name) or math.isinf(getattr(target, name))):
        pytest.skip(f"Blender {bpy.app.version_string} does not store {value} in {prop}")
    study.save_blend(blend)
    line = _one_line(run_python(["-m", "petct_fusion", "render", blend, "--out", str(tmp_path / "x.png"),
                                 "--engine", "reference", "--size", "8", "8"]))
    assert fragment in line and not os.path.exists(tmp_path / "x.png")
