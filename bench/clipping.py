"""Speed against error with a cutaway: each engine against the reference ray
marcher on the same camera, for the same study unclipped and clipped (the front 40% cut by
the box, and an oblique plane), the reference timed in the same run. Records carry
`bench: "shading"` (Cycles, EEVEE) or `bench: "preview"` (the preview's qualities)."""
import os
import tempfile

import bpy

import petct_fusion
from petct_fusion.addon import commands
from petct_fusion.addon.scene import study
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.records import emit, median_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZE = (128, 128)
CUTS = {
    "unclipped": {},
    "box: front 40% cut": {"clip_min": (0.0, 0.4, 0.0)},
    "oblique plane": {"use_clip_plane": True, "clip_plane_normal": (0.6, -0.6, 0.5), "clip_plane_offset": 0.1},
}
ENGINES = (("cycles", 16, "16 spp"), ("cycles", 64, "64 spp"), ("eevee", 1, "from data"),
           ("preview", "full", "full"), ("preview", "interactive", "interactive"))


def run_study(label, blend):
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    for cut, settings in CUTS.items():
        p = obj.petct
        p.clip_min, p.clip_max, p.use_clip_plane = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), False
        for name, value in settings.items():
            setattr(p, name, value)
        t_ref, ref = median_seconds(lambda: commands.render_image(scene, "reference", SIZE)[0], repeats=1)
        for engine, setting, setting_name in ENGINES:
            if engine == "preview":
                run = lambda: commands.render_image(scene, "preview", SIZE, quality=setting)[0]  # noqa: E731
            else:
                run = lambda: commands.render_image(scene, engine, SIZE, setting)[0]  # noqa: E731
            t, img = median_seconds(run, repeats=1 if engine == "cycles" else 3)
            s = compare(img, ref)
            emit({"bench": "preview" if engine == "preview" else "shading",
                  "case": f"{label}, {cut}: {engine} {setting_name}", "study": label, "cut": cut,
                  "engine": engine, "setting": setting_name, "size": list(SIZE),
                  "blender": bpy.app.version_string, "seconds": round(t, 3),
                  "reference_seconds": round(t_ref, 2), "time_ratio_vs_reference": round(t / t_ref, 4),
                  "rmse": round(s["rmse"], 5), "max_abs_error": round(s["max_abs_error"], 4),
                  "psnr_db": round(s["psnr_db"], 2)})


def main():
    petct_fusion.register()
    with tempfile.TemporaryDirectory() as tmp:
        if os.path.isdir(SHARED):
            blend = os.path.join(tmp, "ibsi.blend")
            commands.import_study(os.path.join(SHARED, "CT", "image"), os.path.join(SHARED, "PET", "image"),
                                  blend, log=lambda m: None)
            run_study("IBSI sts001", blend)
        ct_dir, pet_dir, _ = commands.write_phantom_dicom(os.path.join(tmp, "dicom"), ct_spacing_mm=(2.0,) * 3)
        blend = os.path.join(tmp, "phantom.blend")
        commands.import_study(ct_dir, pet_dir, blend, log=lambda m: None)
        run_study("phantom CT 2 mm", blend)


if __name__ == "__main__":
    main()
