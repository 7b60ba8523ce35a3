"""Compressed DICOM in the real application (Debian's Blender 5.2, Python 3.14, nothing but the
extension's own wheels to decode with): the IBSI STS-001 CT and PET stored as JPEG Lossless
(Process 14, Selection Value 1, the syntax most PACS exports use) import and fuse, and the
fused picture is the one the uncompressed series give, pixel for pixel."""
import json
import os
import shutil
import sys

import numpy as np
import pytest

from appkit import OUT, shared

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import compressed_dicom as cd  # noqa: E402


def _record(proc) -> dict:
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("{")))


@pytest.fixture(scope="module")
def studies(app):
    pytest.importorskip("imagecodecs")
    root = os.path.join(OUT, "compressed")
    shutil.rmtree(root, ignore_errors=True)
    sources = {}
    for mod in ("CT", "PET"):
        src = shared("ibsi_sts001_petct_mr", "dicom", mod, "image")
        sources[mod] = {"plain": src, "jpeg": cd.write_series(src, os.path.join(root, "jpeg_ll", mod),
                                                              cd.BY_NAME["JPEGLosslessSV1"])}
    out = {}
    for kind in ("plain", "jpeg"):
        blend = os.path.join(root, kind, "study.blend")
        proc = app.blender_cli("import", "--ct", sources["CT"][kind], "--pet", sources["PET"][kind], "--out", blend)
        out[kind] = {"import": _record(proc), "stderr": proc.stderr}
        image = os.path.join(root, kind, "fused.npy")
        _record(app.blender_cli("render", blend, "--out", image, "--engine", "preview", "--size", "96", "96"))
        out[kind]["image"] = np.load(image)
    return out


def test_jpeg_lossless_ct_and_pet_import_with_the_bundled_decoder(studies):
    plain, jpeg = studies["plain"], studies["jpeg"]
    assert jpeg["import"]["grids"] == plain["import"]["grids"] == {"ct": [198, 202, 59], "pet": [41, 43, 59]}
    assert "no decoder" not in jpeg["stderr"] and "unreadable" not in jpeg["stderr"]


def test_the_fused_picture_of_the_jpeg_study_is_the_uncompressed_one(studies):
    plain, jpeg = studies["plain"]["image"], studies["jpeg"]["image"]
    assert plain.max() > 0.2
    assert ((plain[..., 0] - plain[..., 2]) > 0.2).sum() > 20      # PET's hot colour: fused, not CT alone
    assert np.array_equal(plain, jpeg)
