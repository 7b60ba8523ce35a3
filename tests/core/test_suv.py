"""SUVbw factors: the eight vendor cases, and raw whole-body PET against the IBSI SUV PET."""
import json
import os

import numpy as np
import pytest

from conftest import shared_data_path
from petct_fusion.addon.core import suv

CASES = ["PHILIPS_BQML", "PHILIPS_CNTS_AND_BQML_SUV", "PHILIPS_CNTS_AND_SUV", "SIEMENS",
         "GE_MEDICAL_AND_BQML", "BQML_AC_DT_lessThan_S_DT_SIEMENS", "CPS_AND_BQML_AC_DT_-_S_DT",
         "RADIOPHARM_DATETIME_UNDEFINED"]


@pytest.mark.parametrize("case", CASES)
def test_vendor_suv_factors_match_published_values(case):
    root = shared_data_path("suv_headers_calculate_suv")
    expected = json.load(open(os.path.join(root, "expected_suvbw_factors.json")))["factors"][case]
    instances = json.load(open(os.path.join(root, "metadata", f"{case}-instances.json")))
    result = suv.suv_factor(suv.header_from_json(instances))
    assert result.units == "SUVbw", result.rule
    assert result.factor == pytest.approx(expected, rel=1e-6), result.rule


def test_missing_facts_keep_bqml_and_say_why():
    base = dict(units="BQML", weight_kg=70, dose_bq=3e8, half_life_s=6586.2, series_date="20240101",
                series_time="100000", injection_time="090000")
    assert suv.suv_factor(suv.PetHeader(**base)).units == "SUVbw"
    for missing in ("weight_kg", "dose_bq", "injection_time", "series_time"):
        res = suv.suv_factor(suv.PetHeader(**{**base, missing: None}))
        assert res.factor is None and res.units == "BQML" and "kept Bq/mL" in res.rule
    assert suv.suv_factor(suv.PetHeader(units="CNTS")).factor is None
    admin = suv.suv_factor(suv.PetHeader(**{**base, "decay_correction": "ADMIN"}))
    assert admin.factor == pytest.approx(70000 / 3e8)
    # Injected before midnight, scanned after: the injection is on the previous day.
    night = suv.suv_factor(suv.PetHeader(**{**base, "series_time": "003000", "injection_time": "233000"}))
    assert night.factor == pytest.approx(70000 / (3e8 * 2 ** (-3600 / 6586.2)))


def test_whole_body_raw_pet_to_suv_matches_ibsi_suv_pet():
    """SOURCES.md: the IBSI SUV PET is the raw whole-body PET times one SUV factor on a
    pixel-aligned crop (column offset 59, row offset 45); both are int16 with a slope per
    slice, so a correct conversion lies within half a RescaleSlope of each stored value."""
    import pydicom
    from petct_fusion.addon.core import loaders
    wb, _ = loaders.load_volume(shared_data_path("mirp_sts001_wholebody_pet"), "pet")
    ibsi_dir = shared_data_path("ibsi_sts001_petct_mr", "dicom", "PET", "image")
    ibsi, _ = loaders.load_volume(ibsi_dir, "pet")
    assert wb.units == ibsi.units == "SUVbw"
    assert ibsi.metadata["suv_rule"].startswith("Units GML")
    # Find the IBSI slices in the whole-body grid by world position.
    z_wb = wb.index_to_world(np.c_[np.zeros(wb.shape[2]), np.zeros(wb.shape[2]), np.arange(wb.shape[2])])[:, 2]
    z_ib = ibsi.index_to_world(np.c_[np.zeros(ibsi.shape[2]), np.zeros(ibsi.shape[2]), np.arange(ibsi.shape[2])])[:, 2]
    ks = [int(np.argmin(np.abs(z_wb - z))) for z in z_ib]
    assert np.abs(z_wb[ks] - z_ib).max() < 1e-4  # same slice positions (within 0.1 mm)
    crop = wb.values[59:59 + ibsi.shape[0], 45:45 + ibsi.shape[1], ks]
    np.testing.assert_allclose(ibsi.index_to_world([0, 0, 0]), wb.index_to_world([59, 45, ks[0]]), atol=1e-4)
    def slopes(folder):
        zs, values = [], []
        for d, _, files in os.walk(folder):
            for f in files:
                try:
                    ds = pydicom.dcmread(os.path.join(d, f), stop_before_pixels=True)
                except pydicom.errors.InvalidDicomError:
                    continue  # the licence file
                zs.append(float(ds.ImagePositionPatient[2]))
                values.append(float(ds.RescaleSlope))
        zs, values = np.array(zs), np.array(values)
        return np.array([values[np.argmin(np.abs(zs - z * 1e3))] for z in z_ib])
    # Each side carries its own storage rounding: half a slope of the IBSI SUV slice, plus
    # half a slope of the raw slice converted to SUV.
    bound = 0.5 * slopes(ibsi_dir) + 0.5 * slopes(shared_data_path("mirp_sts001_wholebody_pet")) * wb.metadata["suv_factor"]
    err = np.abs(crop - ibsi.values)
    float32_rounding = 4 * np.finfo(np.float32).eps * np.abs(ibsi.values)
    assert np.all(err <= bound[None, None, :] + float32_rounding)
    rel = err[ibsi.values > 0.5] / ibsi.values[ibsi.values > 0.5]
    assert np.median(rel) < 1e-4
