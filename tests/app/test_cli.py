"""`blender -b -c petct <command>` run for real in the application:
every command, each engine against the reference, Cycles' refusal in a build that
cannot render volumes, and a Blender without the openvdb / OpenImageIO modules."""
import json
import os
import shutil

import numpy as np
import pytest

from appkit import OUT, read_png

FAKE_MODULES = os.path.join(OUT, "fake_modules")


def _record(proc):
    """The command's JSON record: in the application Blender's own banner and log lines
    (which no add-on can silence) come before and after it on standard output."""
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    records = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    assert len(records) == 1, proc.stdout[-3000:]
    return json.loads(records[0])


def _error_line(proc) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("petct_fusion")]
    assert lines, proc.stderr[-3000:]
    return lines[-1]


@pytest.fixture(scope="module")
def renders(app, app_study):
    """The study rendered by each engine (linear .npy) at 48x48 from its camera."""
    out = os.path.join(OUT, "cli")
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    images, procs = {}, {}
    for engine in ("reference", "eevee", "preview", "cycles"):
        path = os.path.join(out, f"{engine}.npy")
        procs[engine] = app.blender_cli("render", app_study, "--out", path, "--engine", engine,
                                        "--size", "48", "48", "--samples", "16")
        if procs[engine].returncode == 0:
            images[engine] = np.load(path)
    return images, procs


def test_extension_installs_and_enables_on_python_314(app):
    proc = app.run(["blender", "-b", "--python-expr",
                    "import bpy, sys; print('ADDON', 'bl_ext.user_default.petct_fusion' in "
                    "bpy.context.preferences.addons, sys.version_info[:2])"])
    assert "ADDON True (3, 14)" in proc.stdout, proc.stdout[-2000:] + proc.stderr[-2000:]


@pytest.mark.parametrize("engine, bound", [("eevee", 0.03), ("preview", 0.01)])
def test_engines_agree_with_the_reference_in_the_application(renders, engine, bound):
    """The agreement tests of the bpy suite, in Debian's Blender 5.2 (measured at 48x48:
    EEVEE 0.004-0.02, preview 0.001-0.003)."""
    images, procs = renders
    assert engine in images, procs[engine].stderr[-2000:]
    ref = images["reference"]
    assert ref.max() > 0.2
    rmse = float(np.sqrt(np.mean((np.clip(images[engine], 0, 1) - np.clip(ref, 0, 1)) ** 2)))
    assert rmse <= bound


def test_cycles_without_volume_support_refuses_with_a_reason(renders):
    """Debian's Cycles is built without NanoVDB and renders every grid black: the render
    is refused with one line saying why and what to use, exit 1, no image written."""
    images, procs = renders
    proc = procs["cycles"]
    if proc.returncode == 0:            # a build whose Cycles renders volumes: it must agree
        rmse = float(np.sqrt(np.mean((np.clip(images["cycles"], 0, 1) - np.clip(images["reference"], 0, 1)) ** 2)))
        assert rmse <= 0.05
        return
    assert proc.returncode == 1
    line = _error_line(proc)
    assert "renders no volume grids" in line and "eevee" in line and "internal error" not in line
    assert not os.path.exists(os.path.join(OUT, "cli", "cycles.npy"))


def test_demo_runs_with_its_default_engine_and_names_the_choice(app):
    """`demo` is the first thing a user runs: its default engine is "auto" (Cycles where this
    build renders volume grids, else EEVEE) and it says which; asked for Cycles on a build
    that cannot, it refuses with the reason."""
    out = os.path.join(OUT, "demo")
    shutil.rmtree(out, ignore_errors=True)
    proc = app.blender_cli("demo", "--out", out, "--size", "32", "32", "--samples", "4", "--ct-spacing", "4")
    record = _record(proc)
    assert f"engine auto: {record['engine']}" in proc.stderr
    assert record["rmse"] <= 0.05   # measured 0.031 with EEVEE (4 mm CT, 32 px)
    assert read_png(record["files"][record["engine"]]).max() > 0.2
    if record["engine"] == "eevee":     # this build's Cycles renders no volumes: asked for, refused
        proc = app.blender_cli("demo", "--out", out, "--size", "32", "32", "--engine", "cycles",
                               "--ct-spacing", "4")
        assert proc.returncode == 1 and "renders no volume grids" in _error_line(proc)


def test_classify_denoise_and_animate_run_in_the_application(app, app_study):
    out = os.path.join(OUT, "commands")
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(out)
    denoised = os.path.join(out, "denoised.blend")
    rec = _record(app.blender_cli("denoise", app_study, "--method", "gaussian", "--out", denoised))
    assert rec["grid"] == "ct_denoised"
    classified = os.path.join(out, "classified.blend")
    rec = _record(app.blender_cli("classify", denoised, "--method", "gradient", "--out", classified))
    assert rec["regions"] and os.path.isfile(rec["histogram"]) and rec["tracked_on"] == "gpu"
    frames = os.path.join(out, "turntable")
    rec = _record(app.blender_cli("animate", classified, "--kind", "turntable", "--frames", "3", "--out", frames,
                                  "--engine", "preview", "--size", "32", "32"))
    assert rec["count"] == 3 and os.path.isfile(rec["mp4"]) and rec["duration_s"] == pytest.approx(3 / 24, abs=0.01)
    assert all(read_png(os.path.join(frames, f"frame_{i:04d}.png")).max() > 0.1 for i in (1, 2, 3))


@pytest.fixture(scope="module")
def fake_modules():
    """A folder whose openvdb and OpenImageIO modules fail to import, as in a Blender built
    without them (put first on Python's path with --python-use-system-env)."""
    os.makedirs(FAKE_MODULES, exist_ok=True)
    for name in ("openvdb", "OpenImageIO"):
        with open(os.path.join(FAKE_MODULES, f"{name}.py"), "w") as f:
            f.write(f"raise ImportError(\"No module named '{name}' (simulated)\")\n")
    return FAKE_MODULES


def _without(app, fake, *args):
    return app.run(["blender", "-b", "--python-use-system-env", "-c", "petct", *args],
                   env={"PYTHONPATH": fake})


def test_commands_refuse_without_openvdb_with_how_to_get_it(app, app_study, fake_modules, phantom_dicom):
    out = os.path.join(OUT, "no_openvdb")
    for args in (("import", "--ct", phantom_dicom[0], "--out", os.path.join(out, "s.blend")),
                 ("render", app_study, "--out", os.path.join(out, "r.png"), "--engine", "reference")):
        proc = _without(app, fake_modules, *args)
        assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
        line = _error_line(proc)
        assert "openvdb" in line and "python3-openvdb" in line and "internal error" not in line
        assert "Traceback" not in proc.stderr
    assert not os.path.exists(os.path.join(out, "s.blend"))


def test_without_openimageio_renders_still_work(app, app_study):
    """PNG and EXR go through Blender's own image code: only TIFF import needs the module."""
    fake = os.path.join(OUT, "fake_oiio")
    os.makedirs(fake, exist_ok=True)
    with open(os.path.join(fake, "OpenImageIO.py"), "w") as f:
        f.write("raise ImportError(\"No module named 'OpenImageIO' (simulated)\")\n")
    out = os.path.join(OUT, "no_oiio", "preview.png")
    rec = _record(_without(app, fake, "render", app_study, "--out", out, "--engine", "preview", "--size", "32", "32"))
    assert read_png(rec["image"]).max() > 0.1
