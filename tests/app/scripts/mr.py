"""A CT+PET+MR study in the application: the live viewport shows the three
fused as the offscreen preview does, the MR's share changes what it shows, and the
sidebar draws the MR panel and the MR weight (only for a study that has an MR)."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402

import driver as d  # noqa: E402

REDRAWS = 3


def setup():
    d.plain_viewport("SOLID")
    obj = d.study()
    obj.petct.preview_quality = "FULL"
    d.frame_study(obj)
    obj.select_set(False)
    counts = d.RESULT.setdefault("panel_draws", {})
    for name in ("PETCT_PT_mr", "PETCT_PT_fusion"):
        getattr(bpy.types, name).append(
            lambda self, context, n=name: counts.__setitem__(n, counts.get(n, 0) + 1))
    d.RESULT["has_mr"] = obj.petct.has_mr()
    d.RESULT["mr_weight"] = obj.petct.mr_weight
    return 1.0


def calibrate():
    d.calibrate_display()
    return 0.5


def fused():
    d.preview_case("three", REDRAWS)
    d.study().petct.mr_weight = 0.0        # the MR's share taken away: CT and PET alone
    return 0.5


def without_mr():
    d.preview_case("no_mr", REDRAWS)
    d.study().petct.mr_weight = 0.3
    return 0.3


d.run([setup, calibrate, fused, without_mr, *d.SIDEBAR_STEPS])
