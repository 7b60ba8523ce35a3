"""Real interaction speed in the Blender application's live viewport.

For the phantom (CT 1 mm), IBSI STS-001 and the synthetic 256x256x100 pair, at the default
viewport of a 1600x1000 window and at a 500x500 viewport: frames per second of real
redraws while the view orbits, the CT spike is dragged, the fusion ratio is dragged and a
clip plane moves; the preview's own share of each frame; the time from the last change
to the full-quality frame. Baselines in the same run: the offscreen preview of the same
view at the same quality, and Blender's own redraw of the same viewport with the study
hidden (what no add-on can go below). Runs tests/app/scripts/interaction.py in
../shared/tools/blender-app (root needed); studies are prepared here with the bpy module.
"""
import os
import sys

import bpy  # noqa: F401 - prepares the studies

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "app"))
sys.path.insert(0, os.path.join(ROOT, "bench"))

import petct_fusion  # noqa: E402
from petct_fusion.addon import commands
from petct_fusion.addon.scene import study  # noqa: E402
from petct_fusion.addon.core.records import emit  # noqa: E402

import appkit  # noqa: E402

OUT = os.path.join(ROOT, "out", "bench", "viewport")
SCREENS = {"default viewport (1600x1000 window)": ("1600x1000x24", False),
           "500x500 viewport": ("500x500x24", True)}


def studies() -> dict:
    import preview as bench_preview
    os.makedirs(OUT, exist_ok=True)
    out = {}
    phantom = os.path.join(OUT, "phantom.blend")
    ct_dir, pet_dir, _ = commands.write_phantom_dicom(os.path.join(OUT, "phantom_dicom"))
    commands.import_study(ct_dir, pet_dir, phantom, log=lambda m: None)
    out["phantom CT 1 mm 312x242x198 + PET 4 mm"] = phantom
    ibsi = os.path.join(OUT, "ibsi.blend")
    commands.import_study(os.path.join(bench_preview.SHARED, "CT", "image"),
                          os.path.join(bench_preview.SHARED, "PET", "image"), ibsi, log=lambda m: None)
    out["IBSI STS-001 CT 198x202x59 + PET 41x43x59"] = ibsi
    synthetic = os.path.join(OUT, "synthetic.blend")
    bench_preview.synthetic_scene(OUT)
    study.save_blend(synthetic)
    out["synthetic pair 256x256x100"] = synthetic
    return out


def main():
    petct_fusion.register()
    if appkit.unavailable():
        sys.exit(f"bench viewport: {appkit.unavailable()}")
    blends = studies()
    app = appkit.install(os.path.join(OUT, "profile"), os.path.join(OUT, "dist"))
    for screen_name, (screen, full_area) in SCREENS.items():
        for study_name, blend in blends.items():
            if os.environ.get("PETCT_BENCH_STUDY", "") not in study_name:   # one study: a quicker run
                continue
            result = app.script("interaction", blend=blend, out=os.path.join(OUT, "run"), screen=screen,
                                env={"PETCT_FULL_AREA": "1" if full_area else "0"}, timeout=1200)
            if not result["ok"]:
                sys.exit(f"bench viewport: {study_name} at {screen_name}: {result.get('error')}"
                         f"{result['stderr'][-2000:]}")
            floor = result["blender_redraw_s"]
            for rec in result["interactions"]:
                emit({"bench": "viewport", "case": f"{study_name}, {screen_name}, {rec['interaction']}",
                      "viewport": result["viewport"], "interaction": rec["interaction"],
                      "fps": round(1.0 / rec["frame_s"], 2),
                      "preview_ms_per_frame": round(1000 * rec["callback_s"], 1),
                      "preview_only_fps": round(1.0 / rec["callback_s"], 1),
                      "blender_redraw_ms_without_study": round(1000 * floor, 1),
                      "interactive_quality": rec["qualities"], "interactive_planes": rec["planes"],
                      "interactive_target": rec["target"],
                      "full_after_last_change_seconds": rec["full_after_s"],
                      "full_frame_seconds": round(rec["full_frame_s"], 3), "full_quality": rec["full_quality"],
                      "full_planes": rec["full_planes"], "full_target": rec["full_target"],
                      "full_refinement_steps": rec["full_steps"],
                      "still_redraw_ms_after_refinement": round(1000 * rec["still_redraw_s"], 1),
                      "still_redraw_kind": rec["still_redraw_kind"],
                      "offscreen_full_seconds_baseline": round(rec["baseline_offscreen_full_s"], 3),
                      "ratio_viewport_to_offscreen_full": round(rec["full_frame_s"] / rec["baseline_offscreen_full_s"], 2)},
                     os.path.join(ROOT, "out", "bench", "viewport.jsonl"))


if __name__ == "__main__":
    main()
