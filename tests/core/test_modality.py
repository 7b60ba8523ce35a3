"""One vocabulary for a modality: keys everywhere, DICOM codes only where DICOM is read or
written, and a file written with codes still reads."""
import numpy as np
import pytest

from petct_fusion.addon.core import modality
from petct_fusion.addon.core.grid import Grid, scaled_affine


def test_dicom_codes_become_keys_and_old_files_still_read():
    assert [modality.key_of_code(m.code) for m in modality.IMAGES] == list(modality.KEYS)
    assert modality.key_of_code("OT") == "ot"          # no record: its code, lower case
    assert modality.stored_key("PT") == "pet" and modality.stored_key("SEG") == "seg"   # files before keys
    assert modality.stored_key("pet") == "pet"


def test_a_grid_refuses_a_dicom_code_for_its_modality():
    with pytest.raises(ValueError, match="not a modality key"):
        Grid(np.zeros((2, 2, 2)), scaled_affine((1, 1, 1)), "PT", "SUVbw")
