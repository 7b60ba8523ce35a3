"""The real Blender application (../shared/tools/blender-app: Debian's Blender 5.2 LTS on
Python 3.14, a virtual screen, Mesa llvmpipe). `make test-app` runs these; `make test`
does not. Where the tool cannot run (not root, or no ../shared), they are skipped with a
message, never passed; in CI (CI=true) a missing tool is a failure.

The session builds the extension zip, installs it into a fresh user profile with Blender's
own `extension install-file` command and turns the splash off; every app run uses that
profile. Outputs go under out/app-tests/ (the tool sees only the checkout and ../shared).
"""
import os
import shutil

import pytest

from appkit import IN_CI, OUT, App, install, unavailable

@pytest.fixture(scope="session")
def app() -> App:
    reason = unavailable()
    if reason:
        if IN_CI:
            pytest.fail(f"application tests cannot run: {reason}")
        pytest.skip(f"application tests skipped: {reason}")
    return install(os.path.join(OUT, "profile"), os.path.join(OUT, "dist"))


@pytest.fixture(scope="session")
def phantom_dicom() -> tuple[str, str]:
    """A coarse NEMA phantom (CT 2 mm, PET 4 mm) as DICOM series, written by the core."""
    from petct_fusion.addon.core import dicom_write, phantom
    folder = os.path.join(OUT, "phantom_dicom")
    ct_dir, pet_dir = os.path.join(folder, "ct"), os.path.join(folder, "pet")
    shutil.rmtree(folder, ignore_errors=True)
    ph = phantom.make_phantom(ct_spacing_mm=(2.0, 2.0, 2.0), pet_spacing_mm=(4.0, 4.0, 4.0))
    info = dicom_write.StudyInfo.new()
    dicom_write.write_ct_series(ph.ct, ct_dir, info)
    dicom_write.write_pet_series(ph.pet, pet_dir, info)
    return ct_dir, pet_dir


@pytest.fixture(scope="session")
def app_study(app, phantom_dicom) -> str:
    """The phantom imported in the application by `blender -b -c petct import`."""
    blend = os.path.join(OUT, "study", "phantom.blend")
    shutil.rmtree(os.path.dirname(blend), ignore_errors=True)
    proc = app.blender_cli("import", "--ct", phantom_dicom[0], "--pet", phantom_dicom[1], "--out", blend)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return blend




@pytest.fixture(scope="session")
def large_ct_dicom() -> str:
    """A CT series long enough (the phantom at 1 mm: 198 slices) to press Esc while it reads."""
    from petct_fusion.addon.core import dicom_write, phantom
    folder = os.path.join(OUT, "phantom_dicom_1mm", "ct")
    shutil.rmtree(os.path.dirname(folder), ignore_errors=True)
    dicom_write.write_ct_series(phantom.make_phantom().ct, folder, dicom_write.StudyInfo.new())
    return folder
