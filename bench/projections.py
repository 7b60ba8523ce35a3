"""Projections on a real study (IBSI STS-001 CT+PET), the cost curve as the image grows, each
figure with its baseline timed in the same run: the reference's MIP, MinIP and mean (the PET
alone, and the fused MIP) against the reference's composite of the same camera; the preview's
projection pass at full and interactive quality against the preview's composite, with its RMSE
against the reference's projection. Orthographic anterior view framing the study (render
--view anterior), Standard view transform, linear RGB."""
import os
import sys
import tempfile

import bpy  # noqa: F401 - the preview needs Blender's GPU module

import petct_fusion
from petct_fusion.addon import commands
from petct_fusion.addon.commands import look
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.records import emit, median_seconds
from petct_fusion.addon.scene import study

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IBSI = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZES = tuple(int(n) for n in os.environ.get("PETCT_BENCH_SIZES", "64,128,256").split(","))
CASES = (("pet mip", 1.0, "mip"), ("pet minip", 1.0, "minip"), ("pet mean", 1.0, "mean"), ("fused mip", 0.7, "mip"))


def main():
    petct_fusion.register()
    with tempfile.TemporaryDirectory() as folder:
        blend = os.path.join(folder, "ibsi.blend")
        commands.import_study(os.path.join(IBSI, "CT", "image"), os.path.join(IBSI, "PET", "image"), blend,
                              log=lambda m: None)
        scene = commands.open_blend(blend)
        obj = study.find_study(scene)
        for size in SIZES:
            look.view_camera(scene, "anterior", None, (size, size))
            commands.render_image(scene, "preview", (size, size))                 # textures and programs built
            t_ref_composite, _ = median_seconds(lambda: commands.render_image(scene, "reference", (size, size)),
                                                repeats=1)
            t_gpu_composite, _ = median_seconds(lambda: commands.render_image(scene, "preview", (size, size)),
                                                repeats=3)
            for name, ratio, projection in CASES:
                obj.petct.fusion_ratio = ratio
                t_ref, (ref, _) = median_seconds(
                    lambda: commands.render_image(scene, "reference", (size, size), projection=projection), repeats=1)
                record = {"bench": "projections", "case": f"IBSI STS-001 {name}, anterior, {size}x{size}",
                          "size": size, "projection": projection, "fusion_ratio": ratio,
                          "reference_seconds": round(t_ref, 3),
                          "reference_composite_seconds": round(t_ref_composite, 3),
                          "reference_ratio_to_composite": round(t_ref / t_ref_composite, 3)}
                for quality in ("full", "interactive"):
                    t_gpu, (gpu, _) = median_seconds(lambda: commands.render_image(
                        scene, "preview", (size, size), quality=quality, projection=projection), repeats=3)
                    stats = compare(gpu, ref)
                    record.update({f"preview_{quality}_seconds": round(t_gpu, 4),
                                   f"preview_{quality}_fps": round(1.0 / t_gpu, 2),
                                   f"preview_{quality}_rmse": round(stats["rmse"], 6),
                                   f"preview_{quality}_max_abs_error": round(stats["max_abs_error"], 4)})
                record.update({"preview_composite_seconds": round(t_gpu_composite, 4),
                               "preview_full_ratio_to_composite": round(record["preview_full_seconds"] /
                                                                        t_gpu_composite, 3)})
                emit(record)
            obj.petct.fusion_ratio = 0.7


if __name__ == "__main__":
    sys.exit(main())
