"""Compressed DICOM as archives send it: every common transfer syntax of a real series
(the IBSI STS-001 CT and PET, re-encoded: tests/compressed_dicom.py) imports as the
uncompressed series does, pixel for pixel for lossless syntaxes, within a stated error for
lossy ones; SimpleITK (GDCM) reading the same compressed files is the independent check.

The decisive test runs with the extension's own wheels only: the wheels inside the built
zip for this Python, installed alone beside numpy (as Blender installs them), in a Python
that sees nothing else; a decoder that only the test environment has (Pillow, pyjpegls,
GDCM) cannot hide a gap there. pydicom's own test files (pydicom and pydicom-data) give
each syntax once more, frame by frame against their uncompressed originals."""
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from conftest import ROOT, shared_data_path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))   # tests/: the shared helpers
import compressed_dicom as cd  # noqa: E402

pydicom = pytest.importorskip("pydicom")
pytest.importorskip("imagecodecs")
KEYS = {"CT": "ct", "PET": "pet"}


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    """{(modality, syntax name): folder}, and the uncompressed folders under (modality, None)."""
    out = {}
    root = tmp_path_factory.mktemp("compressed")
    for mod in KEYS:
        src = shared_data_path("ibsi_sts001_petct_mr", "dicom", mod, "image")
        out[(mod, None)] = src
        for syntax in cd.SYNTAXES:
            out[(mod, syntax.name)] = cd.write_series(src, str(root / mod / syntax.name), syntax)
    return out


def _load(folder, mod):
    from petct_fusion.addon.core import loaders
    grid, _notes = loaders.load_volume(folder, KEYS[mod])
    return grid


def _sitk(folder) -> np.ndarray:
    """SimpleITK's (GDCM's) reading of the series, in our (i, j, k) order."""
    sitk = pytest.importorskip("SimpleITK")
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(folder))
    return sitk.GetArrayFromImage(reader.Execute()).transpose(2, 1, 0).astype(np.float64)


def _stored_step(folder) -> float:
    """The largest RescaleSlope of the series: one stored value in the modality's units."""
    return max(float(pydicom.dcmread(os.path.join(folder, f), stop_before_pixels=True).RescaleSlope)
               for f in os.listdir(folder))


# Lossy syntaxes against the uncompressed series: the encoders' error at these settings
# (RMSE measured: CT 1.41 / 13.3 / 1.80 / 9.22 HU, PET 0.208 / 0.360 / 0.0026 / 0.032 SUV for
# JPEG-LS NEAR 2, JPEG 2000 at 20:1, JPEG extended and baseline at quality 95; the 8-bit copy
# alone quantizes CT to 9.4 HU steps; pyjpegls exceeds NEAR on the signed PET), with a margin: a
# broken decoding (shifted, byte-swapped) lies far beyond.
LOSSY_RMSE = {("CT", "JPEGLSNearLossless"): 1.5, ("CT", "JPEG2000"): 15.0, ("CT", "JPEGExtended12Bit"): 2.0,
              ("CT", "JPEGBaseline8Bit"): 10.0, ("PET", "JPEGLSNearLossless"): 0.25, ("PET", "JPEG2000"): 0.4,
              ("PET", "JPEGExtended12Bit"): 0.004, ("PET", "JPEGBaseline8Bit"): 0.04}


@pytest.mark.parametrize("mod", list(KEYS))
@pytest.mark.parametrize("syntax", [s.name for s in cd.SYNTAXES])
def test_each_syntax_imports_as_the_uncompressed_series(series, mod, syntax):
    base = _load(series[(mod, None)], mod)
    folder = series[(mod, syntax)]
    grid = _load(folder, mod)
    assert grid.shape == base.shape and np.allclose(grid.affine, base.affine)
    if cd.BY_NAME[syntax].lossless:
        assert np.array_equal(grid.values, base.values)
    else:
        rmse = float(np.sqrt(np.mean((grid.values.astype(np.float64) - base.values) ** 2)))
        assert rmse <= LOSSY_RMSE[(mod, syntax)], rmse
        if (mod, syntax) == ("CT", "JPEGLSNearLossless"):   # NEAR = 2: by the standard's definition
            assert np.abs(grid.values - base.values).max() <= cd.NEAR_LOSSLESS_ERROR
    # GDCM decodes the same files: the decoders agree within one stored value (IDCT rounding).
    assert np.abs(_sitk(folder) - grid.values).max() <= 1.0001 * _stored_step(folder) + 1e-4


def test_a_syntax_without_a_decoder_is_refused_with_one_line_naming_it(tmp_path):
    from pydicom.encaps import encapsulate
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    src = shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "image")
    for uid, name in (("1.2.840.10008.1.2.4.102", "MPEG-4 AVC/H.264"),
                      ("1.2.840.10008.1.2.4.93", "JPEG 2000 Part 2"),
                      ("1.2.840.10008.1.2.4.110", "1.2.840.10008.1.2.4.110")):   # JPEG XL: newer than pydicom
        folder = tmp_path / uid
        folder.mkdir()
        for f in sorted(os.listdir(src))[:3]:
            ds = pydicom.dcmread(os.path.join(src, f))
            ds.PixelData = encapsulate([b"\x00" * 64])
            ds["PixelData"].VR = "OB"
            ds.file_meta.TransferSyntaxUID = uid
            ds.preamble = b"\0" * 128
            pydicom.dcmwrite(str(folder / f), ds, implicit_vr=False, little_endian=True, force_encoding=True)
        with pytest.raises(InputError) as e:
            loaders.load_volume(str(folder), "ct")
        message = str(e.value)
        assert name in message and "no decoder bundled here" in message and "\n" not in message


# ------------------------------------------------------------ the extension's own wheels only

ISOLATED = r"""
import json, sys
sys.path[:0] = sys.argv[1].split("|")
import numpy as np
from petct_fusion.addon.core import loaders
import pydicom
from pydicom.pixels import pixel_array
cases = json.loads(open(sys.argv[2]).read())
out = {"modules": sorted(m for m in sys.modules if m.split(".")[0] in
                         ("PIL", "jpeg_ls", "gdcm", "imagecodecs", "skimage", "highdicom", "SimpleITK"))}
for name, (folder, key, npy) in cases["series"].items():
    try:
        grid, _ = loaders.load_volume(folder, key)
        np.save(npy, grid.values)
        out[name] = "ok"
    except Exception as e:
        out[name] = f"{type(e).__name__}: {e}"
for name, (compressed, original) in cases["files"].items():
    try:
        a, b = pixel_array(compressed), pixel_array(original)
        out[name] = "equal" if a.shape == b.shape and np.array_equal(a, b) else f"differ {a.shape} {b.shape}"
    except Exception as e:
        out[name] = f"{type(e).__name__}: {e}"
print("RESULT " + json.dumps(out))
"""


def _wheels_for_this_python(zip_path: str, dest) -> list[str]:
    """The zip's wheels that this interpreter would install (its tags), extracted."""
    from packaging.tags import sys_tags
    from packaging.utils import parse_wheel_filename
    ours = set(sys_tags())
    picked = []
    with zipfile.ZipFile(zip_path) as z:
        for member in z.namelist():
            if member.startswith("wheels/") and member.endswith(".whl"):
                _name, _version, _build, tags = parse_wheel_filename(os.path.basename(member))
                if tags & ours:
                    picked.append(z.extract(member, str(dest)))
    return picked


@pytest.fixture(scope="module")
def isolated_site(extension_zip, tmp_path_factory):
    """sys.path entries of a Python that holds the extension's wheels, numpy and the
    extension itself, and nothing else: the wheels installed with pip --target (dist-info and
    entry points, as Blender installs them), numpy by a link to this environment's."""
    root = tmp_path_factory.mktemp("isolated")
    wheels = _wheels_for_this_python(extension_zip, root / "zip")
    names = {os.path.basename(w).split("-")[0].lower() for w in wheels}
    assert {"pydicom", "pylibjpeg", "pylibjpeg_libjpeg", "pylibjpeg_openjpeg", "pylibjpeg_rle"} <= names, names
    site = root / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                           "--no-deps", "--no-index", "--target", str(site), *wheels],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    extra = root / "numpy_and_extension"
    extra.mkdir()
    import numpy
    numpy_dir = os.path.dirname(numpy.__file__)
    for entry in os.listdir(os.path.dirname(numpy_dir)):
        if entry == "numpy" or entry.startswith(("numpy.libs", "numpy-")):
            os.symlink(os.path.join(os.path.dirname(numpy_dir), entry), extra / entry)
    os.symlink(ROOT, extra / "petct_fusion")
    return [str(site), str(extra)]


def _testdata(name: str) -> str:
    from pydicom.data import get_testdata_file
    path = get_testdata_file(name)
    if path is None:
        pytest.fail(f"pydicom test file {name} missing (pydicom-data is in requirements)")
    return path


# pydicom's test files of one image in several syntaxes (pydicom, and pydicom-data for the
# multi-frame MR): each must decode to its uncompressed original's values exactly.
TEST_FILES = {f"MR_small {s}": (f"MR_small_{s}.dcm", "MR_small.dcm")
              for s in ("RLE", "bigendian", "jp2klossless", "jpeg_ls_lossless")}
TEST_FILES.update({f"emri_small {s}": (f"emri_small_{s}.dcm", "emri_small.dcm")
                   for s in ("RLE", "big_endian", "jpeg_2k_lossless", "jpeg_ls_lossless")})


def test_every_syntax_decodes_with_the_extension_s_own_wheels_only(series, isolated_site, tmp_path):
    cases = {"series": {}, "files": {}}
    for (mod, syntax), folder in series.items():
        if syntax is not None:
            cases["series"][f"{mod} {syntax}"] = (folder, KEYS[mod], str(tmp_path / f"{mod}_{syntax}.npy"))
    for name, (compressed, original) in TEST_FILES.items():
        cases["files"][name] = (_testdata(compressed), _testdata(original))
    spec = tmp_path / "cases.json"
    spec.write_text(json.dumps(cases))
    script = tmp_path / "isolated.py"
    script.write_text(ISOLATED)
    # -I: no user site, no PYTHONPATH; -S: no site-packages at all (only the paths given).
    proc = subprocess.run([sys.executable, "-I", "-S", str(script), "|".join(isolated_site), str(spec)],
                          capture_output=True, text=True, timeout=900, cwd=str(tmp_path))
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    assert line is not None, proc.stdout[-2000:] + proc.stderr[-3000:]
    result = json.loads(line[len("RESULT "):])
    assert result.pop("modules") == [], "a decoder outside the extension's wheels was imported"
    failures = {k: v for k, v in result.items() if v not in ("ok", "equal")}
    assert not failures, failures
    for name, (_folder, key, npy) in cases["series"].items():
        mod, syntax = name.split(" ")
        values = np.load(npy)
        reference = _load(series[(mod, syntax)], mod).values     # this environment's decoders
        if cd.BY_NAME[syntax].lossless:
            assert np.array_equal(values, _load(series[(mod, None)], mod).values), name
        else:   # another decoder of the same lossy file: within one stored value
            assert np.abs(values - reference).max() <= 1.0001 * _stored_step(series[(mod, syntax)]) + 1e-4, name
