"""Real interaction speed in the application's viewport (bench/viewport.py runs this):
frames per second of real redraws while the view orbits, a TF or the fusion ratio is
dragged and a clip plane moves, the time from the last change to the full-quality frame,
and, in the same run, the offscreen preview of the same view (the baseline) and Blender's
own redraw with the study hidden (the floor no add-on can go below)."""
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402
import numpy as np  # noqa: E402
from mathutils import Euler  # noqa: E402

import driver as d  # noqa: E402

mod = d.preview_module()
FRAMES = int(os.environ.get("PETCT_BENCH_FRAMES", 24))
INTERACTIONS = ("orbit", "tf_drag", "fusion_drag", "clip_plane")
FULL_AREA = os.environ.get("PETCT_FULL_AREA") == "1"
state = {"interaction": 0}


def setup():
    win, area, region, space = d.view3d()
    if FULL_AREA:   # the 3D view alone in the window (a small viewport of a given size)
        with d.override():
            bpy.ops.screen.screen_full_area(use_hide_panels=True)
    obj = d.study()
    obj.petct.preview_quality = "ADAPTIVE"
    d.frame_study(obj)
    return 1.0


def floor():
    """Blender's own redraw of this viewport with the study hidden."""
    obj = d.study()
    obj.hide_set(True)
    d.redraw(2)
    times = [d.redraw(1) for _ in range(8)]
    obj.hide_set(False)
    _win, _area, region, _space = d.view3d()
    d.RESULT["viewport"] = [region.width, region.height]
    d.RESULT["blender_redraw_s"] = statistics.median(times)
    d.redraw(2)
    return 1.0


def _change(kind, f):
    _win, _area, _region, space = d.view3d()
    p = d.study().petct
    if kind == "orbit":
        space.region_3d.view_rotation.rotate(Euler((0.0, 0.0, 0.05)))
    elif kind == "tf_drag":
        p.ct.centre += 10.0 if f % 2 == 0 else -9.0     # drifts: the last state is new, not one refined before
    elif kind == "fusion_drag":
        p.fusion_ratio = 0.2 + 0.6 * (f % 12) / 11
    elif kind == "clip_plane":
        p.use_clip_plane = True
        p.clip_plane_normal = (1.0, 0.0, 0.0)
        p.clip_plane_offset = -0.5 + (f % 12) / 11


def interact():
    """One interaction: FRAMES real redraws, each after a change; then the wait for the
    full-quality frame, polled from the event loop."""
    kind = INTERACTIONS[state["interaction"]]
    frames, callbacks, qualities = [], [], set()
    for f in range(FRAMES):
        _change(kind, f)
        t = time.perf_counter()
        d.redraw(1)
        frames.append(time.perf_counter() - t)
        last = mod.last_frame()
        callbacks.append(last["seconds"])
        qualities.add(last["quality"])
    state["changed_at"] = time.monotonic()
    state["record"] = {"interaction": kind, "frame_s": statistics.median(frames),
                       "callback_s": statistics.median(callbacks), "qualities": sorted(qualities),
                       "planes": last["planes"], "target": last["size"]}
    return 0.005


def wait_full():
    """Poll from the event loop until the refine timer has drawn the full-quality frame."""
    last = mod.last_frame()
    elapsed = time.monotonic() - state["changed_at"]
    if not (last.get("done_at", 0) > state["changed_at"] and last["quality"].startswith("full")) and elapsed < 20:
        return d.Again(0.005)
    rec = state["record"]
    rec["full_after_s"] = round(last["done_at"] - state["changed_at"], 3)
    rec["full_frame_s"] = last["seconds"]
    rec["full_steps"] = last.get("steps", 1)
    still = [d.redraw(1) for _ in range(6)]
    rec["still_redraw_s"] = statistics.median(still)
    rec["still_redraw_kind"] = mod.last_redraw().get("kind")
    rec["full_quality"] = last["quality"]
    rec["full_planes"] = last["planes"]
    rec["full_target"] = last["size"]
    rec["baseline_offscreen_full_s"] = offscreen_seconds(last)
    d.RESULT.setdefault("interactions", []).append(rec)
    p = d.study().petct
    p.use_clip_plane = False
    state["interaction"] += 1
    return 0.3


def offscreen_seconds(last) -> float:
    """The same view drawn offscreen at full quality at the refined frame's size, at once (median of 3)."""
    _win, _area, region, space = d.view3d()
    rv3d = space.region_3d
    obj = d.study()
    view = mod.View(np.array(rv3d.view_matrix), np.array(rv3d.window_matrix), space.clip_start,
                    space.clip_end, not rv3d.is_perspective)
    textures = mod.study_textures(obj, obj.petct.preview_bits)
    params = obj.petct.to_params()
    q = mod.frame_quality(textures, params, "full")
    w, h = last["size"]
    target = mod.Target(w, h)
    times = []
    try:
        for _ in range(3):
            t = time.perf_counter()
            target.draw(textures, params, view, q, **mod._draw_options(obj))
            target.sync()
            times.append(time.perf_counter() - t)
    finally:
        target.free()
    return statistics.median(times)


steps = [setup, floor]
for _ in INTERACTIONS:
    steps += [interact, wait_full]
d.run(steps)
