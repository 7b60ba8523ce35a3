"""A study's projection in the real application: the viewport draws the MIP live as the
offscreen preview does; the panel draws the setting; F12 with EEVEE of a study set to MIP is
an error in Blender's report log (see scripts/projection.py)."""
import numpy as np
import pytest

from appkit import offscreen_over_background, viewport_linear

MARGIN = 24   # the region's corner widgets are not the study's pixels


@pytest.fixture(scope="module")
def projection(app, app_study):
    result = app.script("projection", blend=app_study, timeout=600)
    assert result["ok"], result.get("error", "") + result["stderr"][-3000:]
    result["linear"] = viewport_linear(result, MARGIN)
    return result


def _expected(projection, name):
    return offscreen_over_background(projection, name, MARGIN)


@pytest.mark.parametrize("name", ["composite", "mip"])
def test_the_viewport_draws_the_studys_projection_as_the_offscreen_preview(projection, name):
    shown, expected = projection["linear"](name), _expected(projection, name)
    assert expected.max() > 0.3
    assert float(np.sqrt(np.mean((shown - expected) ** 2))) <= 0.003
    assert projection["last_frames"][name]["quality"] == "full"


def test_the_mip_is_not_the_composite(projection):
    assert projection["params_projection"] == "mip"
    mip, composite = projection["linear"]("mip"), projection["linear"]("composite")
    assert np.abs(mip - composite).mean() > 0.01


def test_the_panel_draws_the_setting_and_f12_with_eevee_reports_the_error(projection):
    assert projection["panel_draws"].get("mip", 0) > 0
    reports = "\n".join(projection["f12_reports"])
    assert "EEVEE composites along the ray" in reports and "set Projection to Composite" in reports, reports
