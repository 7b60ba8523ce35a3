"""Shared fixtures. Core tests need numpy only; Blender tests import bpy in-process.

Real-data tests read ../shared/data; when it is missing they fail in CI (CI=true)
and are skipped elsewhere.
"""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")
IN_CI = os.environ.get("CI", "").lower() == "true"


def shared_data_path(*parts) -> str:
    path = os.path.join(SHARED_DATA, *parts)
    if not os.path.exists(path):
        message = f"shared data missing: {path}"
        if IN_CI:
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def blender():
    """bpy with the extension registered (as `python -m petct_fusion` does)."""
    bpy = pytest.importorskip("bpy")
    import petct_fusion
    from petct_fusion.addon.host.bundled import ensure_bundled_modules
    if not petct_fusion.is_registered():
        petct_fusion.register()
    ensure_bundled_modules()  # openvdb, OpenImageIO
    return bpy


@pytest.fixture
def empty_scene(blender):
    from petct_fusion.addon import commands
    return commands.clear_scene()


@pytest.fixture(scope="session")
def small_phantom():
    """A coarse phantom (3 mm CT, 6 mm PET) that renders in a second."""
    from petct_fusion.addon.core import phantom
    return phantom.make_phantom(ct_spacing_mm=(3.0, 3.0, 3.0), pet_spacing_mm=(6.0, 6.0, 6.0))


def run_python(args, env=None, timeout=600):
    """Run the venv's python in a subprocess; returns CompletedProcess (text)."""
    import subprocess
    full_env = dict(os.environ)
    full_env.update(env or {})
    return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=timeout, env=full_env, cwd=ROOT)


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> str:
    """The extension zip as `make build` makes it (scripts/build.py), built once a session."""
    import glob
    out = tmp_path_factory.mktemp("dist")
    proc = run_python([os.path.join(ROOT, "scripts", "build.py"), "--out", str(out)], timeout=1200)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    zips = glob.glob(str(out / "petct_fusion-*.zip"))
    assert len(zips) == 1, zips
    return zips[0]


def front_ortho_camera(width, height, scale_m, distance_m=0.5):
    """Orthographic camera in front of the patient (looking along +Y), radiological."""
    from petct_fusion.addon.core.camera import CameraModel
    m = np.array([[1, 0, 0, 0], [0, 0, -1, -distance_m], [0, 1, 0, 0], [0, 0, 0, 1]], float)
    return CameraModel(m, width, height, "ORTHO", ortho_scale=scale_m, clip_start=0.01,
                       clip_end=2 * distance_m)


def import_phantom(tmp_path_factory, name, ct_mm, pet_mm):
    """The phantom written as DICOM and imported through the user's path; returns the .blend."""
    from petct_fusion.addon import commands
    folder = tmp_path_factory.mktemp(name)
    ct_dir, pet_dir, _ = commands.write_phantom_dicom(str(folder / "dicom"), ct_spacing_mm=(ct_mm,) * 3,
                                                      pet_spacing_mm=(pet_mm,) * 3)
    blend = str(folder / "study.blend")
    info = commands.import_study(ct_dir, pet_dir, blend, log=lambda m: None)
    return blend, info


# The shading hard cases' study (tests/helpers.py), shared by the hard-case and cutaway tests.
@pytest.fixture
def hard_study(blender, empty_scene, tmp_path):
    def make(case):
        from mathutils import Matrix
        from petct_fusion.addon.scene import study
        from helpers import CASES, SIZE, study_grids
        ct, pet = study_grids(extremes=case == "int16_extremes", non_finite=case == "non_finite_voxels")
        obj = study.create_study_object([ct, pet], str(tmp_path / "hard.vdb"))
        p = obj.petct
        p.ct.centre, p.ct.left_width, p.ct.right_width, p.ct.alpha_min, p.ct.alpha_max = 300, 400, 300, 0.0, 0.05
        p.ct.window_lo, p.ct.window_hi = -1000, 1000
        p.pet.centre, p.pet.left_width, p.pet.right_width, p.pet.alpha_max = 10, 8, 2, 0.3
        p.fusion_ratio = 0.6
        if CASES[case]:
            CASES[case](p)
        scene = blender.context.scene
        cam = blender.data.objects.new("cam", blender.data.cameras.new("cam"))
        scene.collection.objects.link(cam)
        scene.camera = cam
        cam.data.type, cam.data.ortho_scale = "ORTHO", 0.12
        cam.data.clip_start, cam.data.clip_end = 0.01, 1.0
        cam.matrix_world = Matrix(front_ortho_camera(*SIZE, 0.12, 0.3).matrix_world)
        return scene, obj
    return make
