"""Files across Blender lines: studies saved by the bpy module of Blender
5.3 and of 4.5 LTS, and one whose material lost its drivers, opened in the application
(Debian's 5.2): the look is kept (the load handler rebuilds what is missing and says so
once), the viewport shows the fused preview, and EEVEE renders what the reference does."""
import os
import shutil
import subprocess

import numpy as np
import pytest

from appkit import OUT, ROOT, crop, display_decoder, read_png

LINES = {"bpy 5.3": "latest", "bpy 4.5 LTS": "lts"}


def _python(flavour: str) -> str:
    venv = subprocess.run([os.path.join(ROOT, "scripts", "venv.sh"), flavour], capture_output=True, text=True,
                          timeout=1800, cwd=ROOT)
    assert venv.returncode == 0, venv.stderr[-2000:]
    return os.path.join(venv.stdout.strip().splitlines()[-1], "bin", "python")


@pytest.fixture(scope="module")
def studies(phantom_dicom) -> dict:
    out = {}
    for label, flavour in LINES.items():
        blend = os.path.join(OUT, "cross", flavour, "study.blend")
        shutil.rmtree(os.path.dirname(blend), ignore_errors=True)
        proc = subprocess.run([_python(flavour), "-m", "petct_fusion", "import", "--ct", phantom_dicom[0],
                               "--pet", phantom_dicom[1], "--out", blend], capture_output=True, text=True,
                              timeout=900, cwd=ROOT)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[label] = blend
    # A study whose material lost its drivers (as a file from another line may come).
    damaged = os.path.join(OUT, "cross", "damaged", "study.blend")
    shutil.rmtree(os.path.dirname(damaged), ignore_errors=True)
    os.makedirs(os.path.dirname(damaged))
    shutil.copy(out["bpy 5.3"], damaged)
    shutil.copy(os.path.splitext(out["bpy 5.3"])[0] + ".vdb", os.path.splitext(damaged)[0] + ".vdb")
    strip = ("import bpy, sys; bpy.ops.wm.open_mainfile(filepath=sys.argv[-1]); "
             "m = [o for o in bpy.data.objects if o.type == 'VOLUME'][0].data.materials[0]; "
             "m.node_tree.animation_data_clear(); bpy.ops.wm.save_mainfile()")
    proc = subprocess.run([_python("latest"), "-c", strip, damaged], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out["damaged (no drivers)"] = damaged
    return out


@pytest.mark.parametrize("label", [*LINES, "damaged (no drivers)"])
def test_a_study_from_another_line_keeps_its_look(app, studies, label):
    result = app.script("cross_version", blend=studies[label],
                        out=os.path.join(OUT, "cross_version", label.split()[0]), timeout=600)
    assert result["ok"], result.get("error", "") + result["stderr"][-2000:]
    rebuilt = [ln for ln in result["stderr"].splitlines() if "rebuilt the material" in ln]
    assert len(rebuilt) == (1 if label.startswith("damaged") else 0), result["stderr"][-2000:]
    assert result["drivers"] >= 18 and "PET/CT Preview" in result["modifiers"]
    decode, _ = display_decoder(result)
    shot, bg = (decode(crop(read_png(result["screenshots"][n]["path"]), result["screenshots"][n]["viewport"]))
                for n in ("viewport", "background"))
    rgba = np.load(result["offscreen"])
    expected = np.clip(rgba[..., :3] + (1 - rgba[..., 3:4]) * bg, 0, 1)
    assert expected.max() > 0.3
    m = 24
    assert float(np.sqrt(np.mean((shot[m:-m, m:-m] - expected[m:-m, m:-m]) ** 2))) <= 0.003


@pytest.mark.parametrize("label", list(LINES))
def test_eevee_renders_a_study_from_another_line_as_the_reference_does(app, studies, label):
    folder = os.path.dirname(studies[label])
    images = {}
    for engine in ("eevee", "reference"):
        path = os.path.join(folder, f"{engine}.npy")
        proc = app.blender_cli("render", studies[label], "--out", path, "--engine", engine, "--size", "48", "48")
        assert proc.returncode == 0, proc.stderr[-2000:]
        images[engine] = np.clip(np.load(path), 0, 1)
    assert images["reference"].max() > 0.2
    assert float(np.sqrt(np.mean((images["eevee"] - images["reference"]) ** 2))) <= 0.03
