"""The viewport draw handler: each visible study drawn over the 3D viewport with its depth
against the scene's meshes; interactive frames while the view or a setting changes, then the
still view refined to full quality at full resolution a step at a time from a timer, and
only composited once done."""
from __future__ import annotations

import time

import bpy
import gpu
import numpy as np

from ...host import caches
from ...core import slicing
from ...core.errors import InputError
from .frame import Target, View, _draw_options, frame_quality, make_frame
from .occluders import _forget_changed_geometry, occluder_batches
from .programs import composite_shader
from .textures import study_textures
from ...host.bundled import missing_modules

INTERACTION_SETTLE_S = 0.25   # a view unchanged this long is "still": draw at full quality
_handle = None
# Per viewport region and study: the last view key and when it changed (two viewports of
# one study each refine on their own); the viewport targets; the measured fragment rate.
# One fragment rate per quality: a small interactive frame's fixed costs would make a full
# frame look dearer than it is.
# The frames drawn per slot: "interactive" (key, target) and "refined" (_Refinement);
# "last_frame" is the last frame finished, "last_redraw" what the last redraw did.
_state = {"views": {}, "timer": False, "step_timer": False, "steps_in_timer": True, "targets": {},
          "interactive": caches.cache("preview interactive frames"), "refined": caches.cache("preview refined frames"),
          "last_frame": {}, "last_redraw": {},
          "rates": {name: slicing.FragmentRate() for name in slicing.QUALITIES}}


def _view_key(context, obj):
    rv3d = context.region_data
    p = obj.petct
    return (tuple(v for row in rv3d.view_matrix for v in row),
            tuple(v for row in rv3d.window_matrix for v in row),
            context.region.width, context.region.height,
            repr(p.to_params().to_dict()), repr(_draw_options(obj)))


def _studies(context):
    return [o for o in context.visible_objects
            if o.type == "VOLUME" and o.petct.is_study and o.petct.preview_enabled]


def _draw_viewport():
    context = bpy.context
    region, rv3d = context.region, context.region_data
    if region is None or rv3d is None:
        return
    studies = _studies(context)
    if not studies or missing_modules():   # the panel says what is missing, once
        return
    # Creating an offscreen in this callback (a new target on a resize or a quality
    # change) leaves Blender 5.2 with another framebuffer bound than the viewport's: the
    # first frame into a new target composited nowhere, and the view stayed empty until
    # the next redraw. Composites go to the framebuffer bound on entry. (Binding it
    # around the whole handler fails: its exit finds the other one bound.)
    viewport_fb = gpu.state.active_framebuffer_get()
    occluders = occluder_batches(context, studies)
    for obj in studies:
        try:
            _draw_study(context, region, rv3d, obj, viewport_fb, occluders)
        except InputError:
            continue


def _draw_study(context, region, rv3d, obj, viewport_fb, occluders=()):
    """One study in one viewport: while the view or a setting changes, the interactive frame;
    once still, the full frame refined a step per redraw (the last frame shown meanwhile),
    then only composited until something changes."""
    p = obj.petct
    textures = study_textures(obj, p.preview_bits)
    key = (_view_key(context, obj), id(textures), _occluder_key(occluders))
    now = time.monotonic()
    slot = (region.as_pointer(), obj.name)
    last = _state["views"].get(slot)
    if last is None or key != last[0]:
        last = _state["views"][slot] = (key, now)
        _state["refined"].pop(slot, None)    # a refinement under way is abandoned
        _schedule_refine()
    moving = now - last[1] < INTERACTION_SETTLE_S
    space = context.space_data
    view = View(np.array(rv3d.view_matrix), np.array(rv3d.window_matrix),
                space.clip_start, space.clip_end, not rv3d.is_perspective)
    job = _FrameJob(slot, key, textures, p.to_params(), view, _draw_options(obj), occluders,
                    region.width, region.height)
    setting = p.preview_quality
    if setting == "INTERACTIVE" or (setting == "ADAPTIVE" and moving):
        target = _interactive_frame(job, fitted=setting == "ADAPTIVE")
    else:   # Full draws the whole frame at once; Adaptive a step per redraw
        target = _refined_frame(job, step_s=None if setting == "FULL" else REFINE_STEP_S)
        if target is None:   # refining: the last frame meanwhile (this redraw's record: the step)
            step = _state["last_redraw"]
            target = _interactive_frame(job, fitted=True)
            _state["last_redraw"] = step
    with viewport_fb.bind():
        composite(target.offscreen.texture_color, region.width, region.height)


# A refinement step's GPU time: a still view being refined answers input within it (plus
# Blender's own redraw), and the full frame arrives after a few steps.
REFINE_STEP_S = 0.1


class _FrameJob:
    """What one viewport frame of a study is drawn from (a key that changes with any of it)."""

    def __init__(self, slot, key, textures, params, view, options, occluders, width, height):
        self.slot, self.key, self.textures, self.params, self.view = slot, key, textures, params, view
        self.options, self.occluders, self.width, self.height = options, occluders, width, height


class _Refinement:
    """A still view's full frame at the region's full resolution, drawn a few planes per
    redraw into its own target; once done, only composited."""

    def __init__(self, key, target, frame, quality):
        self.key, self.target, self.frame, self.quality = key, target, frame, quality
        self.next_plane, self.seconds, self.steps, self.started = 0, 0.0, 0, time.monotonic()

    @property
    def done(self) -> bool:
        return self.next_plane >= self.frame.plan.planes


def _occluder_key(occluders) -> tuple:
    return tuple((id(batch), np.asarray(m).tobytes()) for batch, m in occluders)


def _interactive_frame(job: _FrameJob, fitted: bool) -> "Target":
    """The interactive frame (fitted to its time budget where `fitted`), drawn once per key."""
    drawn = _state["interactive"].get(job.slot)
    if drawn is not None and drawn[0] == job.key:
        _state["last_redraw"] = {"kind": "composite", "quality": _state["last_frame"].get("quality")}
        return drawn[1]
    rate = _state["rates"]["interactive"]
    q = frame_quality(job.textures, job.params, "interactive")
    if fitted:
        q = _fit_to_time(job.textures, job.params, job.view, q, job.width, job.height, job.options, rate)
    w = max(1, int(job.width * q.resolution_scale))
    h = max(1, int(job.height * q.resolution_scale))
    target = _viewport_target(job.slot, w, h)
    t = time.perf_counter()
    plan = target.draw(job.textures, job.params, job.view, q, occluders=job.occluders, **job.options)
    target.sync()   # the composite needs the frame anyway; timing it feeds the budget
    seconds = time.perf_counter() - t
    pixels, _ = _frame_cost(job.textures, job.params, job.view, q, w, h, job.options)
    rate.add(seconds, pixels * plan.planes)
    _state["interactive"][job.slot] = (job.key, target)
    _record_frame(q.name, plan.planes, (w, h), seconds, steps=1)
    return target


def _refined_frame(job: _FrameJob, step_s: float | None) -> "Target | None":
    """The full frame at full resolution: composited once done. step_s None draws all of it
    now; otherwise it is drawn a step of about step_s at a time from a timer (between steps
    Blender handles input; no redraw of the region is needed for a step), and None is
    returned until the last step has been drawn."""
    r = _state["refined"].get(job.slot)
    if r is not None and r.key == job.key and r.done:
        _state["last_redraw"] = {"kind": "composite", "quality": r.quality.name}
        return r.target
    if r is None or r.key != job.key:
        r = _state["refined"][job.slot] = _start_refinement(job)
    if step_s is None:
        _refine_step(r, None)
        return r.target
    if not _state["steps_in_timer"]:     # no GPU context in timers here: a step per redraw
        _refine_step(r, step_s)
        if r.done:
            return r.target
    _schedule_step()
    return None


def _refine_step(r: "_Refinement", step_s: float | None):
    """Planes for about step_s (None: all that are left) drawn into the refinement's target."""
    rate = _state["rates"]["full"]
    plan = r.frame.plan
    pixels = slicing.covered_pixels(plan.box_lo, plan.box_hi, r.frame.view_projection, r.target.width,
                                    r.target.height)
    count = plan.planes if step_s is None else slicing.planes_per_step(step_s, pixels, rate.seconds_per_fragment)
    t = time.perf_counter()
    with r.target.offscreen.bind():
        r.frame.draw(r.next_plane, r.next_plane + count)
    r.target.sync()
    seconds = time.perf_counter() - t
    count = min(count, plan.planes - r.next_plane)
    rate.add(seconds, pixels * count)
    r.next_plane += count
    r.seconds += seconds
    r.steps += 1
    _state["last_redraw"] = {"kind": "refine", "quality": r.quality.name, "seconds": seconds}
    if r.done:
        _record_frame(r.quality.name, plan.planes, (r.target.width, r.target.height), r.seconds, steps=r.steps)


def _start_refinement(job: _FrameJob) -> _Refinement:
    q = frame_quality(job.textures, job.params, "full")
    target = _viewport_target((job.slot, "refined"), job.width, job.height)
    with target.offscreen.bind():
        gpu.state.active_framebuffer_get().clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        frame = make_frame(job.textures, job.params, job.view, q, occluders=job.occluders, **job.options)
    return _Refinement(job.key, target, frame, q)


def _record_frame(quality: str, planes: int, size, seconds: float, steps: int):
    rates = _state["rates"]
    _state["last_frame"] = {"quality": quality, "planes": planes, "size": size, "seconds": seconds,
                            "steps": steps, "seconds_per_fragment": rates["full"].seconds_per_fragment,
                            "done_at": time.monotonic()}
    _state["last_redraw"] = {"kind": "draw", "quality": quality, "seconds": seconds}


def composite(texture, width: int, height: int):
    """The frame (premultiplied linear RGBA, any resolution: filtered up) over the whole
    region: over black exactly what an offscreen render writes."""
    shader, batch = composite_shader()
    shader.bind()
    shader.uniform_sampler("image", texture)
    gpu.state.blend_set("ALPHA_PREMULT")
    batch.draw(shader)
    gpu.state.blend_set("NONE")


def _frame_cost(textures, params, view, q, width, height, options):
    grids = list(textures.grids.values())
    visible = textures.visible_box(params)
    if visible is None:
        return 0.0, 0.0
    return slicing.frame_cost(grids, view.cam_pos, view.view_dir, view.projection @ view.view_matrix,
                              q, width, height, options["clip"], visible)


def _fit_to_time(textures, params, view, q, width, height, options, rate=None):
    """The quality fitted to its time budget at the measured fragment rate (fit_to_time);
    in the viewport the time budget takes the place of the fixed fragment budget."""
    from dataclasses import replace
    rate = rate or _state["rates"]["full"]
    pixels, planes = _frame_cost(textures, params, view, q, width, height, options)
    q = replace(q, max_fragments=None)
    return slicing.fit_to_time(q, pixels, min(planes, q.max_planes), rate.seconds_per_fragment)


def last_frame() -> dict:
    """The last frame the viewport finished (quality, planes, size, seconds, steps, done_at):
    for tests and benchmarks."""
    return dict(_state["last_frame"])


def last_redraw() -> dict:
    """What the last redraw did: "draw" (a frame finished), "refine" (a step of the still
    frame) or "composite" (a finished frame shown again, nothing drawn)."""
    return dict(_state["last_redraw"])


def _viewport_target(slot, w: int, h: int) -> Target:
    target = _state["targets"].get(slot)
    if target is None or (target.width, target.height) != (w, h):
        if target is not None:
            target.free()
        target = _state["targets"][slot] = Target(w, h)
    return target


def _schedule_step():
    """The refinement's next steps from a timer, one per call, input handled between them;
    each finished frame redraws the viewports (which composite it). Where a timer cannot
    draw (no GPU context), the viewports are redrawn instead and each redraw draws a step."""
    if _state["step_timer"]:
        return
    _state["step_timer"] = True

    def step():
        pending = [r for r in _state["refined"].values() if not r.done]
        if pending and _state["steps_in_timer"]:
            try:
                _refine_step(pending[0], REFINE_STEP_S)
            except (RuntimeError, SystemError):
                _state["steps_in_timer"] = False
        if pending and (not _state["steps_in_timer"] or pending[0].done):
            _tag_viewports()
        if _state["steps_in_timer"] and any(not r.done for r in _state["refined"].values()):
            return 0.0
        _state["step_timer"] = False
        return None
    bpy.app.timers.register(step, first_interval=0.0)


def _tag_viewports():
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def _schedule_refine():
    """After the view settles, redraw once more at full quality."""
    if _state["timer"]:
        return
    _state["timer"] = True

    def refine():
        latest = max((changed for _key, changed in _state["views"].values()), default=0.0)
        if time.monotonic() - latest < INTERACTION_SETTLE_S:
            return INTERACTION_SETTLE_S
        _state["timer"] = False
        _tag_viewports()
        return None
    bpy.app.timers.register(refine, first_interval=INTERACTION_SETTLE_S)


def register():
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_viewport, (), "WINDOW", "POST_PIXEL")
    if _forget_changed_geometry not in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.append(_forget_changed_geometry)


def unregister():
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None
    if _forget_changed_geometry in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_forget_changed_geometry)
    caches.clear("preview")
    for target in _state["targets"].values():
        target.free()
    _state["targets"].clear()
    _state["views"].clear()
    _state.update(timer=False, step_timer=False, last_frame={}, last_redraw={})


def is_registered() -> bool:
    return _handle is not None
