"""Speed against error of Blender's engines: Cycles at 1, 4, 16, 64 samples and EEVEE at a
few volume settings, each against the reference ray marcher (timed too) on the same camera,
for the phantom and the real IBSI PET/CT study. Writes docs/shading_speed_error.png."""
import os
import sys
import tempfile

import bpy

import petct_fusion
from petct_fusion.addon import commands
from petct_fusion.addon.scene import render_settings
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.records import emit, median_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZE = (128, 128)
# EEVEE: Blender's defaults, then the settings chosen from the data with coarser tiles.
EEVEE_CASES = [("defaults (tile 8, 64 samples, exponential)", {"volumetric_tile_size": "8", "volumetric_samples": 64,
                "volumetric_sample_distribution": 0.8, "use_volume_custom_range": False}),
               ("from data, tile 4", {"volumetric_tile_size": "4"}),
               ("from data, tile 2", {"volumetric_tile_size": "2"}),
               ("from data (tile 1)", {})]


def eevee_with(overrides):
    """render_settings.configure, then the case's EEVEE settings over those from the data (the
    scene's sync from its data is off meanwhile, or it would put them back)."""
    original = render_settings.configure

    def patched(scene, engine, *args, **kw):
        original(scene, engine, *args, **kw)
        if engine == "eevee":
            for key, value in overrides.items():
                setattr(scene.eevee, key, value)
    return patched


def record(records, r):
    emit(r)
    records.append(r)


def run_case(label, blend, records):
    scene = commands.open_blend(blend)
    t_ref, ref = median_seconds(lambda: commands.render_image(scene, "reference", SIZE)[0], repeats=1)
    base = {"bench": "shading", "blender": bpy.app.version_string, "size": list(SIZE),
            "reference_seconds": round(t_ref, 2)}
    for samples in (1, 4, 16, 64):
        t, img = median_seconds(lambda: commands.render_image(scene, "cycles", SIZE, samples)[0],
                                repeats=3 if samples < 64 else 1)
        s = compare(img, ref)
        record(records, {**base, "case": f"{label}: Cycles {samples} spp", "engine": "cycles",
                             "study": label, "setting": f"{samples} spp", "seconds": round(t, 2),
                             "time_ratio_vs_reference": round(t / t_ref, 3), "rmse": round(s["rmse"], 5),
                             "max_abs_error": round(s["max_abs_error"], 4), "psnr_db": round(s["psnr_db"], 2)})
    original = render_settings.configure
    for name, overrides in EEVEE_CASES:
        render_settings.configure = eevee_with(overrides)
        scene.petct_render_from_data = not overrides
        try:
            t, img = median_seconds(lambda: commands.render_image(scene, "eevee", SIZE, 1)[0], repeats=3)
        finally:
            render_settings.configure = original
            scene.petct_render_from_data = True
        s = compare(img, ref)
        record(records, {**base, "case": f"{label}: EEVEE {name}", "engine": "eevee", "study": label,
                             "setting": name, "seconds": round(t, 2), "time_ratio_vs_reference": round(t / t_ref, 3),
                             "rmse": round(s["rmse"], 5), "max_abs_error": round(s["max_abs_error"], 4),
                             "psnr_db": round(s["psnr_db"], 2)})


def plot(records, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("shading: matplotlib missing, no plot", file=sys.stderr)
        return
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for study_label in sorted({r["study"] for r in records}):
        for engine, marker in (("cycles", "o-"), ("eevee", "s--")):
            rows = [r for r in records if r["study"] == study_label and r["engine"] == engine]
            ax.plot([r["seconds"] for r in rows], [r["rmse"] for r in rows], marker,
                    label=f"{engine.capitalize()} - {study_label}")
            for r in rows:
                ax.annotate(r["setting"].split(" (")[0][:14], (r["seconds"], r["rmse"]), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
    ax.axhline(0.02, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"render seconds ({SIZE[0]}x{SIZE[1]}, 2 CPU cores)")
    ax.set_ylabel("RMSE against the reference ray marcher")
    ax.set_title(f"Speed against error, Blender {bpy.app.version_string}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)


def main():
    petct_fusion.register()
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        ct_dir, pet_dir, _ = commands.write_phantom_dicom(os.path.join(tmp, "dicom"))
        blend = os.path.join(tmp, "phantom.blend")
        commands.import_study(ct_dir, pet_dir, blend, log=lambda m: None)
        run_case("phantom", blend, records)
        if os.path.isdir(SHARED):
            blend = os.path.join(tmp, "ibsi.blend")
            commands.import_study(os.path.join(SHARED, "CT", "image"), os.path.join(SHARED, "PET", "image"),
                                  blend, log=lambda m: None)
            run_case("IBSI sts001", blend, records)
    plot(records, os.path.join(ROOT, "docs", "shading_speed_error.png"))


if __name__ == "__main__":
    if sys.argv[1:2] == ["--plot-only"]:  # redraw the figure from out/bench/shading.jsonl
        import json
        with open(os.path.join(ROOT, "out", "bench", "shading.jsonl")) as f:
            plot([json.loads(line) for line in f], os.path.join(ROOT, "docs", "shading_speed_error.png"))
    else:
        main()
