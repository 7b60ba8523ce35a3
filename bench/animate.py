"""Cycles animations: `animate --engine cycles` (one process; Cycles' persistent data keeps the
prepared scene from frame to frame) against the same frames as separate renders (persistent
data off: what `render` pays each time, without its process start and file open), in the same
run, on the IBSI PET/CT study. A turntable moves only the camera, so its frames after the
first reuse the volume preparation; a TF sweep changes the density every frame, so Cycles
prepares it again (shown for contrast).

    .venv/bin/python bench/animate.py        (PETCT_ANIMATE_FRAMES=24 by default)
"""
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZE = (96, 96)
SAMPLES = 16


def separate_renders(scene, kind, frames, out_dir):
    """Each frame as a `render` call would make it: the frame's settings applied, then one
    render with persistent data off."""
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    settings, todo = animate.plan_animation(scene, kind, frames, out_dir, "cycles", SIZE, SAMPLES)
    obj = study.find_study(scene)
    values = animate.animation.schedule(kind, frames, settings["start"], settings["end"])
    saved = animate._save_state(scene, obj, "ct")
    scene.render.use_persistent_data = False
    seconds = []
    try:
        for index in todo:
            animate._apply(scene, obj, kind, float(values[index - 1]), "ct", "y", saved)
            t = time.perf_counter()
            commands.render_image(scene, "cycles", SIZE, SAMPLES)
            seconds.append(time.perf_counter() - t)
    finally:
        animate._restore_state(scene, obj, "ct", saved)
    return seconds


def main():
    import bpy
    import petct_fusion
    from petct_fusion.addon.commands import animate
    from petct_fusion.addon import commands
    from petct_fusion.addon.core.records import emit
    petct_fusion.register()
    frames = int(os.environ.get("PETCT_ANIMATE_FRAMES", "24"))
    with tempfile.TemporaryDirectory(prefix="petct_bench_animate_") as tmp:
        blend = os.path.join(tmp, "ibsi.blend")
        commands.import_study(os.path.join(SHARED, "CT", "image"), os.path.join(SHARED, "PET", "image"), blend,
                              log=lambda m: None)
        for kind, count in (("turntable", frames), ("tf-sweep", max(2, frames // 4))):
            scene = commands.open_blend(blend)
            commands.render_image(scene, "cycles", SIZE, SAMPLES)   # Cycles' kernels loaded for both
            t = time.perf_counter()
            animate.animate_scene(scene, kind, count, os.path.join(tmp, kind), "cycles", SIZE, SAMPLES, mp4=False)
            t_animate = time.perf_counter() - t
            scene = commands.open_blend(blend)
            per_frame = separate_renders(scene, kind, count, os.path.join(tmp, kind + "_separate"))
            t_separate = sum(per_frame)
            emit({"bench": "animate", "case": f"ibsi_sts001 PET/CT {kind}, {count} frames, {SIZE[0]}x{SIZE[1]}, "
                                              f"Cycles {SAMPLES} spp",
                  "blender": bpy.app.version_string, "frames": count,
                  "animate_seconds": round(t_animate, 2), "animate_fps": round(count / t_animate, 4),
                  "separate_seconds": round(t_separate, 2), "separate_fps": round(count / t_separate, 4),
                  "separate_first_frame_seconds": round(per_frame[0], 2),
                  "speedup": round(t_separate / t_animate, 2)})


if __name__ == "__main__":
    main()
