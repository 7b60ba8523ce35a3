"""One preview frame: view-aligned planes (core/slicing.py) drawn back to front with
premultiplied "over" blending into a float target, every modality sampled in its own index
space with the spike, lookup table, fusion and opacity correction per fragment (SPEC 1-6).
A frame can be drawn whole or a few planes at a time (SliceFrame); render_array is the
offscreen path of tests, benchmarks and `render --engine preview`."""
from __future__ import annotations

from dataclasses import replace

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core import reference, slicing
from ...core.camera import CameraModel
from ...core.modality import KEYS
from ...core.transfer import MAX_LH_REGIONS
from .occluders import _draw_occluder_depth
from .programs import (FULL_SCREEN, LH_SLOTS, UBO_ARRAYS, UBO_MATRICES, UBO_VECTORS, _matrix, projection_shader,
                       slice_shader)
from .textures import StudyTextures, ensure_gpu, study_textures
from ...scene.study import camera_model
from ...state import clip_of


class View:
    """What the preview needs of a camera: matrices (numpy, 4x4), position, axis, range."""

    def __init__(self, view_matrix, projection, near_m, far_m, is_ortho):
        self.view_matrix = np.asarray(view_matrix, float)
        self.projection = np.asarray(projection, float)
        cam = np.linalg.inv(self.view_matrix)
        self.cam_pos = cam[:3, 3]
        self.view_dir = -cam[:3, 2] / np.linalg.norm(cam[:3, 2])
        self.near_m, self.far_m, self.is_ortho = near_m, far_m, is_ortho

    @classmethod
    def from_camera(cls, camera: CameraModel) -> "View":
        return cls(slicing.view_matrix(camera), slicing.projection_matrix(camera),
                   camera.clip_start, camera.clip_end, camera.kind == "ORTHO")


def _set(u: dict, name: str, value):
    u[name] = np.asarray(value, np.float64)


def _ubo_buffer(u: dict):
    """std140 bytes of the block: matrices column by column, then the vectors."""
    parts = ([u[n].T.ravel() for n in UBO_MATRICES] + [u[n].ravel() for n in UBO_VECTORS]
             + [u.get(n, np.zeros((MAX_LH_REGIONS, 4))).ravel() for n in UBO_ARRAYS])
    flat = np.concatenate(parts).astype(np.float32)
    return gpu.types.Buffer("FLOAT", flat.size, flat)


def lh_key_of(textures: "StudyTextures", params):
    """The modality drawn by its LH regions (a modality key), or None."""
    return next((k for k, style in params.styles.items() if style.regions and textures.lh(k)), None)


def frame_quality(textures: "StudyTextures", params, q) -> slicing.Quality:
    """The quality a frame is drawn at: LH regions need LH_PLANES_FACTOR times the planes."""
    q = slicing.quality(q)
    return slicing.lh_quality(q) if lh_key_of(textures, params) else q


def draw_slices(textures: StudyTextures, params, view: View, q="full", clip=None, spacing_m=None,
                preintegrate=False, occluders=()):
    """Draw the planes into the bound framebuffer (premultiplied, back to front), behind
    the occluders' depth (drawn first: (batch, 4x4 world matrix) pairs, see
    occluder_batches), or a projection's one pass. `q` is used as given (see frame_quality).
    Returns the slicing plan (plane count and spacing) for reports."""
    frame = make_frame(textures, params, view, q, clip, spacing_m, preintegrate, occluders)
    frame.draw(0, frame.plan.planes)
    return frame.plan


def make_frame(textures: StudyTextures, params, view: View, q="full", clip=None, spacing_m=None,
               preintegrate=False, occluders=()):
    """The frame of the parameters' projection: slices for composite, else one ray-marching pass."""
    kind = ProjectionFrame if params.projection != "composite" else SliceFrame
    return kind(textures, params, view, q, clip, spacing_m, preintegrate, occluders)


class SliceFrame:
    """One frame's planes, shader and uniforms, drawn into the bound framebuffer all at once
    or a few planes at a time (the viewport's refinement): parts drawn in order blend
    exactly as the whole frame does, since every plane is blended over the ones behind it."""

    def __init__(self, textures: StudyTextures, params, view: View, q="full", clip=None, spacing_m=None,
                 preintegrate=False, occluders=()):
        grids = list(textures.grids.values())
        q = slicing.quality(q)
        self.occluders = occluders
        self.view_projection = view.projection @ view.view_matrix
        visible = textures.visible_box(params)
        if visible is None:            # no transfer function can show anything
            self.plan = slicing.plan(grids, view.cam_pos, view.view_dir, view.near_m, view.far_m, q,
                                     visible=(np.zeros(3), np.zeros(3)))
            return
        pixels = None
        if q.max_fragments:
            fb = gpu.state.active_framebuffer_get()
            w, h = fb.viewport_get()[2:]
            lo, hi = slicing.frame_box(grids, clip, visible)
            pixels = slicing.covered_pixels(lo, hi, self.view_projection, w, h)
        self.plan = slicing.plan(grids, view.cam_pos, view.view_dir, view.near_m, view.far_m, q,
                                 clip, spacing_m, pixels, visible)
        if len(self.plan.triangles):
            self._uniforms(textures, params, view, clip, preintegrate)

    def _uniforms(self, textures, params, view, clip, preintegrate):
        styles = params.styles
        lh_key = lh_key_of(textures, params)
        lh_slot = LH_SLOTS.get(lh_key, 0)
        preintegrate = preintegrate and not lh_slot   # LH regions are not pre-integrated
        self.shader = slice_shader(preintegrate, lh_slot)
        self.samplers = samplers = []
        u = {}
        if lh_slot:
            _set_lh_regions(samplers, u, textures.lh(lh_key), styles[lh_key].regions)
        for key in KEYS:
            tex = textures.modalities.get(key) if key in styles else None
            style = styles.get(key) or next(iter(styles.values()))   # an image the study lacks: its slot draws nothing
            if tex is None:
                _set(u, f"{key}Size", (1.0, 1.0, 1.0, 0.0))
                _set(u, f"{key}IndexFromWorld", np.eye(4))
                samplers.append((f"{key}Volume", textures._dummy3d))
            else:
                _set(u, f"{key}Size", (*map(float, tex.size), 1.0))
                _set(u, f"{key}IndexFromWorld", tex.index_from_world)
                samplers.append((f"{key}Volume", tex.texture))
            s = style.spike
            empty = tex.empty_below if tex is not None else -3.0e38
            _set(u, f"{key}Spike", (s.centre, max(s.left_width, 0.0), max(s.right_width, 0.0), empty))
            _set(u, f"{key}AmpWindow", (float(np.clip(s.alpha_min, 0, 1)), float(np.clip(s.alpha_max, 0, 1)),
                                        style.window_lo, style.window_hi))
            decode = tex.decode if tex is not None else (0.0, 1.0)
            _set(u, f"{key}Decode", (decode[0], decode[1], 0.0, 0.0))
            samplers.append((f"{key}Lut", textures.lut(style.lut).texture))
            if preintegrate and tex is not None:
                table_tex, (lo, hi) = textures.preintegrated(key, style)
                samplers.append((f"{key}PreTable", table_tex))
                _set(u, f"{key}Pre", (lo, hi, 1.0, 0.0))
            else:
                if preintegrate:
                    samplers.append((f"{key}PreTable", textures._dummy2d))
                _set(u, f"{key}Pre", (0.0, 1.0, 0.0, 0.0))
        _set(u, "camPos", (*map(float, view.cam_pos), 1.0 if view.is_ortho else 0.0))
        _set(u, "viewDir", (*map(float, view.view_dir), self.plan.spacing_m))
        shares = params.shares()
        _set(u, "fusion", (0.0, params.unit_distance_mm * 1e-3, 0.0, 0.0))
        _set(u, "shares", (*(shares[k] for k in KEYS), 0.0))
        _set_clip(u, clip)
        self.ubo = gpu.types.GPUUniformBuf(_ubo_buffer(u))

    def draw(self, first: int, stop: int):
        """Planes first..stop-1 (back to front); the occluders' depth with the first part."""
        vertices = self.plan.vertices_of(first, stop)
        if not len(vertices):
            return
        if self.occluders and first == 0:
            _draw_occluder_depth(self.occluders, self.view_projection)
        shader = self.shader
        batch = batch_for_shader(shader, "TRIS", {"pos": vertices})
        shader.bind()
        shader.uniform_float("ViewProjectionMatrix", _matrix(self.view_projection))
        for name, texture in self.samplers:
            shader.uniform_sampler(name, texture)
        shader.uniform_block("P", self.ubo)
        gpu.state.blend_set("ALPHA_PREMULT")
        gpu.state.depth_test_set("LESS_EQUAL" if self.occluders else "NONE")
        gpu.state.depth_mask_set(False)
        batch.draw(shader)
        gpu.state.blend_set("NONE")
        gpu.state.depth_test_set("NONE")


def projection_step_m(grids, q) -> float:
    """A projection's step along the rays: the contract's (a quarter of the smallest spacing of
    the sampled grids, so that still frames take the reference's samples) at full quality and
    above; coarser below in proportion to the quality's planes per voxel."""
    contract = reference.default_step_m(grids)
    return contract / min(1.0, slicing.quality(q).planes_per_voxel)


class ProjectionFrame(SliceFrame):
    """One preview frame of a projection (the contract's section 6a): a single full-screen
    pass in which each fragment marches its ray (project.frag.glsl), since the GPU's blend
    modes hold no maximum for slices. Drawn whole (one "plane"); scene meshes do not cut
    its rays; LH regions, which define opacity, play no part."""

    def __init__(self, textures: StudyTextures, params, view: View, q="full", clip=None, spacing_m=None,
                 preintegrate=False, occluders=()):
        self.occluders = ()
        self.projection = params.projection
        self.view_projection = view.projection @ view.view_matrix
        shares = params.shares()
        grids = [g for key, g in textures.grids.items() if key in params.styles and shares.get(key, 0.0) > 0.0]
        lo, hi = slicing.frame_box(grids or list(textures.grids.values()), clip)
        step = spacing_m or (projection_step_m(grids, q) if grids else 1.0)
        self.plan = slicing.SlicePlan(np.zeros((0, 3), np.float32), step, 1 if grids else 0, lo, hi)
        if grids:
            plain = replace(params, styles={k: replace(st, regions=()) for k, st in params.styles.items()})
            self._uniforms(textures, plain, view, clip, False)

    def draw(self, first: int, stop: int):
        if first > 0 or stop < 1 or not self.plan.planes:
            return
        shader = projection_shader(self.projection)
        batch = batch_for_shader(shader, "TRIS", {"pos": FULL_SCREEN})
        shader.bind()
        shader.uniform_float("WorldFromClip", _matrix(np.linalg.inv(self.view_projection)))
        for name, texture in self.samplers:
            shader.uniform_sampler(name, texture)
        shader.uniform_block("P", self.ubo)
        gpu.state.blend_set("ALPHA_PREMULT")
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
        batch.draw(shader)
        gpu.state.blend_set("NONE")


def _set_lh_regions(samplers: list, u, fl_fh, regions):
    fl_tex, fh_tex = fl_fh
    samplers += [("flVolume", fl_tex.texture), ("fhVolume", fh_tex.texture)]
    box = np.zeros((MAX_LH_REGIONS, 4))
    colour = np.zeros((MAX_LH_REGIONS, 4))
    for n, r in enumerate(tuple(regions)[:MAX_LH_REGIONS]):
        box[n] = (r.fl_lo, r.fl_hi, r.fh_lo, r.fh_hi)
        colour[n] = (*r.colour, float(np.clip(r.opacity, 0.0, 1.0)))
    _set(u, "lhBox", box)
    _set(u, "lhColour", colour)


def buffer_array(buf) -> np.ndarray:
    """A gpu.types.Buffer as numpy (a view: copy it to keep it). Blender 4.5's buffer
    protocol reports Fortran strides for memory laid out in C order, so there the view is
    rebuilt with C strides over the same memory."""
    a = np.asarray(buf)
    if bpy.app.version >= (5, 0, 0) or a.ndim < 2:
        return a
    strides = tuple(int(np.prod(a.shape[n + 1:])) * a.itemsize for n in range(a.ndim))
    return np.lib.stride_tricks.as_strided(a, a.shape, strides)


class Target:
    """A reusable offscreen buffer (the viewport path and the benchmarks draw into one)."""

    # Full float by default: hundreds of planes blended in half float lost about 1% of a
    # bright study's radiance (the viewport against its offscreen render, IBSI CT+PET+MR,
    # 263 planes: RMSE 0.0032 -> 0.0012, frame time unchanged).
    def __init__(self, width: int, height: int, fmt: str = "RGBA32F"):
        self.width, self.height, self.format = width, height, fmt
        self.offscreen = gpu.types.GPUOffScreen(width, height, format=fmt)

    def draw(self, textures, params, view, q="full", **kw):
        """Draw a frame at q as given (the viewport fits it first) or, for a quality
        name, at that quality (frame_quality)."""
        if isinstance(q, str):
            q = frame_quality(textures, params, q)
        with self.offscreen.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            plan = draw_slices(textures, params, view, q, **kw)
        return plan

    def sync(self):
        """Wait for the GPU: read one pixel back (a frame counts as done only then)."""
        with self.offscreen.bind():
            gpu.state.active_framebuffer_get().read_color(0, 0, 1, 1, 4, 0, "FLOAT")

    def free(self):
        self.offscreen.free()


def render_array(textures: StudyTextures, params, camera: CameraModel, q="full",
                 background=(0.0, 0.0, 0.0), **kw):
    """Offscreen preview frame as linear RGB (height, width, 3), row 0 on top, like the
    reference renderer. Returns (image, plan)."""
    ensure_gpu()
    w, h = camera.width, camera.height
    offscreen = gpu.types.GPUOffScreen(w, h, format="RGBA32F")
    try:
        with offscreen.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            plan = draw_slices(textures, params, View.from_camera(camera),
                               frame_quality(textures, params, q), **kw)
        pixels = buffer_array(offscreen.texture_color.read())
    finally:
        offscreen.free()
    rgba = pixels.reshape(h, w, 4)[::-1]
    rgb = rgba[..., :3] + (1.0 - rgba[..., 3:4]) * np.asarray(background, np.float32)
    return rgb.astype(np.float64), plan


def render_object(scene, obj, size=None, q="full", bits="16", projection: str | None = None,
                  background=(0.0, 0.0, 0.0)):
    """The preview of a study object from the scene camera, as a reference-like array."""
    bpy.context.view_layer.update()
    cam = camera_model(scene, size=size)
    params = obj.petct.to_params()
    params.projection = projection or params.projection    # None: the study's own
    return render_array(study_textures(obj, bits), params, cam, q, background, **_draw_options(obj))


def _draw_options(obj) -> dict:
    """The study's clipping and pre-integration settings as draw_slices keywords."""
    p = obj.petct
    return dict(clip=clip_of(obj), preintegrate=p.preview_preintegrated)


def _set_clip(u, clip):
    """The clip's uniforms: its box and plane in object space and the world -> object map
    (an unbounded box and a zero plane when nothing is clipped)."""
    if clip is None:
        _set(u, "objectFromWorld", np.eye(4))
        _set(u, "clipLo", (-3.0e38, -3.0e38, -3.0e38, 0.0))
        _set(u, "clipHi", (3.0e38, 3.0e38, 3.0e38, 0.0))
        _set(u, "clipPlane", (0.0, 0.0, 0.0, 0.0))
        return
    _set(u, "objectFromWorld", clip.world_to_object)
    _set(u, "clipLo", (*map(float, clip.box_lo), 0.0))
    _set(u, "clipHi", (*map(float, clip.box_hi), 0.0))
    _set(u, "clipPlane", tuple(map(float, clip.plane)) if clip.plane is not None else (0.0, 0.0, 0.0, 0.0))
