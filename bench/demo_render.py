"""The demo scene: Cycles render time and RMSE against the reference ray marcher (the
baseline, timed in the same run), at the demo's size, for a few sample counts."""
import os
import tempfile

import bpy

import petct_fusion
from petct_fusion.addon import commands
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.records import emit, median_seconds

SIZE = (256, 256)


def main():
    petct_fusion.register()
    with tempfile.TemporaryDirectory() as tmp:
        ct_dir, pet_dir, _ = commands.write_phantom_dicom(os.path.join(tmp, "dicom"))
        blend = os.path.join(tmp, "phantom.blend")
        commands.import_study(ct_dir, pet_dir, blend, log=lambda m: None)
        scene = bpy.context.scene
        t_ref, ref = median_seconds(lambda: commands.render_image(scene, "reference", SIZE)[0], repeats=1)
        for samples in (16, 64):
            t_cyc, img = median_seconds(lambda: commands.render_image(scene, "cycles", SIZE, samples)[0],
                                        repeats=3 if samples <= 16 else 1)
            stats = compare(img, ref)
            emit({"bench": "demo_render", "case": f"phantom CT 1 mm / PET 4 mm, {SIZE[0]}x{SIZE[1]}, "
                                                  f"Cycles {samples} spp",
                  "blender": bpy.app.version_string, "cycles_samples": samples,
                  "cycles_seconds": round(t_cyc, 2), "reference_seconds": round(t_ref, 2),
                  "time_ratio_cycles_over_reference": round(t_cyc / t_ref, 3),
                  "rmse": round(stats["rmse"], 5), "max_abs_error": round(stats["max_abs_error"], 4),
                  "psnr_db": round(stats["psnr_db"], 2)})


if __name__ == "__main__":
    main()
