"""Real-time preview: view-aligned slices drawn with the `gpu` module (SPEC 1-6).

One 3D texture per modality at its native resolution (16-bit float, or 8-bit with a
value range), sampled in the modality's own index space; spike, lookup table, fusion
and opacity correction are evaluated per fragment from uniforms, so a TF or fusion
change uploads nothing. The planes come from core/slicing.py, drawn back to front with
premultiplied "over" blending into a float offscreen buffer.

Used three ways: `render_array` (tests, benchmarks, `render --engine preview`), and
the viewport draw handler (`register` / `unregister`), which redraws at interactive
quality while the view or a parameter changes and at full quality once it is still.
"""
from __future__ import annotations

import time

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from .core import bricks, preintegration, slicing
from .core.camera import CameraModel
from .core.errors import InputError
from .core.grid import block_mean, empty_volume, texture_factors, transpose_into
from .core.modality import KEYS
from .core.transfer import ALPHA_CLAMP, LUTS, MAX_LH_REGIONS, WIDTH_EPS, lut_colour

LUT_TEXELS = 1024          # piecewise-linear tables resampled finely enough (error < 1e-3)
BIT_DEPTHS = ("16", "8")
LH_BITS = "32"             # FL/FH are compared against region edges: full float, as the reference

_VERTEX = """
void main()
{
  worldPos = pos;
  gl_Position = ViewProjectionMatrix * vec4(pos, 1.0);
}
"""

_FRAGMENT = """
float spike_alpha(float x, vec4 tf, vec2 amp)
{
  /* SPEC 2; zero widths are steps (the node groups divide by the same epsilon). */
  float d = x - tf.x;
  float left = clamp(d / max(tf.y, WIDTH_EPS) + 1.0, 0.0, 1.0);
  float right = clamp(1.0 - d / max(tf.z, WIDTH_EPS), 0.0, 1.0);
  float a = clamp(amp.x + (amp.y - amp.x) * min(left, right), 0.0, 1.0);
  return (x < tf.w) ? 0.0 : a;  /* empty space */
}

vec3 lut_colour(sampler2D lut, float x, vec2 window)
{
  float span = window.y - window.x;
  float u = (span != 0.0) ? clamp((x - window.x) / span, 0.0, 1.0) : float(x >= window.x);
  return texture(lut, vec2((u * (LUT_TEXELS - 1.0) + 0.5) / LUT_TEXELS, 0.5)).rgb;
}

float sample_value(sampler3D vol, mat4 index_from_world, vec4 size, vec4 decode, vec3 p,
                   out bool inside)
{
  vec3 idx = (index_from_world * vec4(p, 1.0)).xyz;
  /* SPEC 1: outside the voxel-centre box the modality contributes nothing. */
  inside = !(any(lessThan(idx, vec3(0.0))) || any(greaterThan(idx, size.xyz - 1.0)));
  return decode.x + decode.y * texture(vol, (idx + 0.5) / size.xyz).r;
}

#ifdef LH_REGIONS
/* transfer.region_alpha_colour over the classified modality's FL and FH textures (same
 * index space as its values): the largest opacity of the rectangles holding (FL, FH), and
 * their opacity-weighted mean colour. */
float lh_regions(mat4 index_from_world, vec4 size, out vec3 colour)
{
  colour = vec3(0.0);
  bool inside;
  vec4 as_is = vec4(0.0, 1.0, 0.0, 0.0);  /* full float: no decoding */
  float fl = sample_value(flVolume, index_from_world, size, as_is, worldPos, inside);
  float fh = sample_value(fhVolume, index_from_world, size, as_is, worldPos, inside);
  if (!inside) {
    return 0.0;
  }
  float a = 0.0, weight = 0.0;
  vec3 premult = vec3(0.0);
  for (int n = 0; n < MAX_LH_REGIONS; n++) {
    vec4 box = P.lhBox[n];
    if (fl >= box.x && fl <= box.y && fh >= box.z && fh <= box.w) {
      float w = clamp(P.lhColour[n].a, 0.0, 1.0);
      a = max(a, w);
      weight += w;
      premult += w * P.lhColour[n].rgb;
    }
  }
  colour = (weight > 0.0) ? premult / weight : vec3(0.0);
  return a;
}
#endif

/* Alpha and colour of one modality at worldPos, sampled in its own index space. With
 * pre-integration (pre.z > 0) they are the means over the segment to back_pos. */
float modality(sampler3D vol, sampler2D lut, PRE_TABLE_ARG mat4 index_from_world,
               vec4 size, vec4 tf, vec4 amp_window, vec4 decode, vec4 pre, vec3 back_pos,
               out vec3 colour)
{
  colour = vec3(0.0);
  if (size.w == 0.0) {
    return 0.0;
  }
  bool inside;
  float x = sample_value(vol, index_from_world, size, decode, worldPos, inside);
  if (!inside) {
    return 0.0;
  }
#ifdef PREINTEGRATE
  bool back_inside;
  float xb = sample_value(vol, index_from_world, size, decode, back_pos, back_inside);
  xb = back_inside ? xb : x;
  vec2 uv = (clamp((vec2(x, xb) - pre.x) / (pre.y - pre.x), 0.0, 1.0) * (PRE_TEXELS - 1.0) + 0.5) /
            PRE_TEXELS;
  vec4 m = texture(pre_table, uv);  /* (mean alpha * colour, mean alpha) */
  colour = (m.a > 0.0) ? m.rgb / m.a : vec3(0.0);
  return clamp(m.a, 0.0, 1.0);
#else
  float a = spike_alpha(x, tf, amp_window.xy);
  if (a > 0.0) {  /* most fragments are empty space: no table fetch for them */
    colour = lut_colour(lut, x, amp_window.zw);
  }
  return a;
#endif
}

void main()
{
  /* The cutaway (core/clipping.py), in the study's object space: inside the kept box and
   * behind the plane (edges kept). Without a clip the box is unbounded and the plane zero. */
  vec3 objPos = (P.objectFromWorld * vec4(worldPos, 1.0)).xyz;
  if (any(lessThan(objPos, P.clipLo.xyz)) || any(greaterThan(objPos, P.clipHi.xyz)) ||
      dot(P.clipPlane.xyz, objPos) > P.clipPlane.w) {
    discard;
  }
  bool ortho = P.camPos.w > 0.5;
  vec3 ray = ortho ? P.viewDir.xyz : normalize(worldPos - P.camPos.xyz);
  /* This fragment's step along its own ray: the plane spacing over the cosine to the
   * view axis (1 in orthographic views). */
  float step_m = P.viewDir.w / (ortho ? 1.0 : max(dot(ray, P.viewDir.xyz), 1e-3));
  vec3 back_pos = worldPos + ray * step_m;
  /* SPEC 5 over the study's images (transfer.fuse_shares): share x alpha each. */
  float alpha_f = 0.0;
  vec3 premult = vec3(0.0);
FUSE_MODALITIES
  if (alpha_f <= 0.0) {
    discard;
  }
  vec3 colour = premult / alpha_f;
  /* SPEC 4: extinction per metre, then the opacity of the fragment's step. */
  float sigma = -log(1.0 - min(alpha_f, ALPHA_CLAMP)) / P.fusion.y;
  float alpha_d = 1.0 - exp(-sigma * step_m);
  fragColor = vec4(colour * alpha_d, alpha_d);
}
"""

_MODALITY_SAMPLE = """
  vec3 c_{k};
#if defined(LH_REGIONS) && LH_REGIONS == {slot}
  float a_{k} = (P.{k}Size.w == 0.0) ? 0.0 : lh_regions(P.{k}IndexFromWorld, P.{k}Size, c_{k});
#else
  float a_{k} = modality({k}Volume, {k}Lut, PRE_TABLE({k}PreTable) P.{k}IndexFromWorld, P.{k}Size,
                         P.{k}Spike, P.{k}AmpWindow, P.{k}Decode, P.{k}Pre, back_pos, c_{k});
#endif
  float w_{k} = P.shares.{channel} * a_{k};
  alpha_f += w_{k};
  premult += w_{k} * c_{k};"""
# One block per image modality, in modality.KEYS order: its LH slot is its place from 1,
# its share the same channel of P.shares.
_FRAGMENT = _FRAGMENT.replace("FUSE_MODALITIES", "".join(
    _MODALITY_SAMPLE.format(k=k, slot=n + 1, channel="xyzw"[n]) for n, k in enumerate(KEYS)))
LH_SLOTS = {k: n + 1 for n, k in enumerate(KEYS)}

# The uniform block: only vec4 and mat4 members, so std140 packs them with no padding.
UBO_MATRICES = (*(f"{k}IndexFromWorld" for k in KEYS), "objectFromWorld")
UBO_VECTORS = (*(f"{k}{name}" for name in ("Size", "Spike", "AmpWindow", "Decode", "Pre") for k in KEYS),
               "camPos", "viewDir", "fusion", "shares", "clipLo", "clipHi", "clipPlane")
# Then the LH regions: (FL low, FL high, FH low, FH high) and (colour, opacity) per slot.
UBO_ARRAYS = ("lhBox", "lhColour")
_UBO_SOURCE = "struct PetctSliceParams {\n%s};\n" % "".join(
    [f"  mat4 {n};\n" for n in UBO_MATRICES] + [f"  vec4 {n};\n" for n in UBO_VECTORS]
    + [f"  vec4 {n}[{MAX_LH_REGIONS}];\n" for n in UBO_ARRAYS])

_shader_cache = {}


def _shader(preintegrate: bool = False, lh_slot: int = 0):
    """The slice shader, built once per session and variant (create_from_info works on
    every backend). The pre-integrated and LH variants are separate programs, so the plain
    one pays nothing for them. lh_slot: 0 none, else LH_SLOTS of the modality classified
    by LH regions."""
    key = ("preintegrated" if preintegrate else "plain", lh_slot)
    if key in _shader_cache:
        return _shader_cache[key]
    iface = gpu.types.GPUStageInterfaceInfo("petct_slice_iface")
    iface.smooth("VEC3", "worldPos")
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_out(iface)
    info.push_constant("MAT4", "ViewProjectionMatrix")
    info.typedef_source(_UBO_SOURCE)
    info.uniform_buf(0, "PetctSliceParams", "P")
    for n, k in enumerate(KEYS):   # three slots per modality: volume, LUT, pre-integration table
        info.sampler(3 * n, "FLOAT_3D", f"{k}Volume")
        info.sampler(3 * n + 1, "FLOAT_2D", f"{k}Lut")
        if preintegrate:
            info.sampler(3 * n + 2, "FLOAT_2D", f"{k}PreTable")
    if preintegrate:
        info.define("PREINTEGRATE", "1")
        info.define("PRE_TABLE_ARG", "sampler2D pre_table,")
        info.define("PRE_TABLE(name)", "name,")
    else:
        info.define("PRE_TABLE_ARG", "")
        info.define("PRE_TABLE(name)", "")
    if lh_slot:
        info.sampler(3 * len(KEYS), "FLOAT_3D", "flVolume")
        info.sampler(3 * len(KEYS) + 1, "FLOAT_3D", "fhVolume")
        info.define("LH_REGIONS", str(int(lh_slot)))
        info.define("MAX_LH_REGIONS", str(MAX_LH_REGIONS))
    info.define("WIDTH_EPS", f"{WIDTH_EPS:.9e}")
    info.define("ALPHA_CLAMP", f"{ALPHA_CLAMP:.9f}")
    info.define("LUT_TEXELS", f"{float(LUT_TEXELS):.1f}")
    info.define("PRE_TEXELS", f"{float(preintegration.TABLE_SIZE):.1f}")
    info.fragment_out(0, "VEC4", "fragColor")
    info.vertex_source(_VERTEX)
    info.fragment_source(_FRAGMENT)
    shader = gpu.shader.create_from_info(info)
    _shader_cache[key] = shader
    return shader


def ensure_gpu():
    """Make the gpu module usable. Blender 5.2+ has gpu.init() for background mode;
    older versions need one EEVEE render to create the GPU context first."""
    init = getattr(gpu, "init", None)
    if init is not None:
        try:
            init()
        except Exception:
            pass  # already initialised, or an interactive session
    try:
        gpu.platform.backend_type_get()
        return
    except SystemError:
        pass
    _initialise_with_eevee()
    try:
        gpu.platform.backend_type_get()
    except SystemError as exc:
        raise InputError("the GPU preview needs a GPU context, which this Blender cannot "
                         "create in background mode") from exc


def _initialise_with_eevee():
    """Render one tiny EEVEE frame of an empty temporary scene (Blender < 5.2)."""
    import os
    import tempfile
    from .engines import blender_id
    scene = bpy.data.scenes.new("petct_gpu_init")
    try:
        scene.render.engine = blender_id("eevee")
        scene.render.resolution_x = scene.render.resolution_y = 4
        cam = bpy.data.objects.new("petct_gpu_init", bpy.data.cameras.new("petct_gpu_init"))
        scene.collection.objects.link(cam)
        scene.camera = cam
        with tempfile.TemporaryDirectory() as tmp:
            scene.render.filepath = os.path.join(tmp, "init.png")
            bpy.ops.render.render(write_still=True, scene=scene.name)
    finally:
        for cam in [o for o in scene.objects]:
            data = cam.data
            bpy.data.objects.remove(cam)
            bpy.data.cameras.remove(data)
        bpy.data.scenes.remove(scene)


# ---------------------------------------------------------------- textures

def _linear_filtering(texture):
    """Hardware (tri)linear interpolation. Blender < 5 has no filter_mode: its Python
    textures are bound with linear filtering already."""
    set_filter = getattr(texture, "filter_mode", None)
    if set_filter is not None:
        set_filter(True)


TEXEL_BYTES = {"8": 1, "16": 2, LH_BITS: 4}


class ModalityTexture:
    """One modality on the GPU: its 3D texture, how to decode it, and its index map."""

    def __init__(self, grid, bits: str = "16", factors=None):
        """`factors`: the block sizes of a reduction (core.grid.block_mean) when the grid is
        beyond the GPU's 3D texture size or memory budget; by default from texture_factors."""
        if bits not in BIT_DEPTHS + (LH_BITS,):
            raise ValueError(f"bit depth must be one of {BIT_DEPTHS}")
        self.full_shape = grid.shape
        self.reduction = tuple(factors or texture_factors(grid.shape, TEXEL_BYTES[bits]))
        grid = block_mean(grid, self.reduction)   # the grid this texture holds (its own lattice)
        self.grid = grid
        values = grid.sanitized().astype(np.float32, copy=False)  # NaN and inf -> background (SPEC 2)
        nx, ny, nz = values.shape
        # OpenGL's x runs fastest: upload the [i, j, k] array in k, j, i order. Staged in a
        # volume without huge-page advice, plane by plane: 9.2 s -> 0.3-0.5 s for a 512x512x300 CT.
        texels = empty_volume((nz, ny, nx))
        transpose_into(texels, values)
        flat = texels.ravel()
        if bits == "8":
            lo, hi = float(flat.min()), float(flat.max())
            scale = (hi - lo) or 1.0
            flat = np.round((flat - lo) / scale * 255.0) / 255.0
            fmt, self.decode = "R8", (lo, scale)
        else:
            fmt, self.decode = ("R32F" if bits == LH_BITS else "R16F"), (0.0, 1.0)
        buf = gpu.types.Buffer("FLOAT", flat.size, flat.astype(np.float32, copy=False))
        self.texture = gpu.types.GPUTexture((nx, ny, nz), format=fmt, data=buf)
        _linear_filtering(self.texture)
        self.brick_ranges = bricks.brick_ranges(values)   # empty-space skipping (visible_box)
        self.size = (nx, ny, nz)
        self.bytes = flat.size * TEXEL_BYTES[bits]
        self.index_from_world = np.linalg.inv(grid.affine)
        self.empty_below = float(grid.empty_below) if np.isfinite(grid.empty_below) else -3.0e38


class LutTexture:
    def __init__(self, name: str):
        u = np.arange(LUT_TEXELS) / (LUT_TEXELS - 1)  # texel i holds L(i / (N - 1))
        rgb = lut_colour(u, name, 0.0, 1.0)
        rgba = np.concatenate([rgb, np.ones((LUT_TEXELS, 1))], axis=1).astype(np.float32).ravel()
        self.texture = gpu.types.GPUTexture((LUT_TEXELS, 1), format="RGBA32F",
                                            data=gpu.types.Buffer("FLOAT", rgba.size, rgba))
        _linear_filtering(self.texture)


class StudyTextures:
    """The GPU copy of a study: built once per (VDB file, bit depth); TF, LUT window and
    fusion changes reuse it. `uploads` counts volume uploads (tests check it)."""
    uploads = 0

    def __init__(self, grids: dict, bits: str = "16", lh_grids: dict | None = None):
        self.bits = bits
        self.lh_grids = lh_grids or {}   # modality key -> (FL grid, FH grid), uploaded on first use
        self._lh = {}
        self.modalities = {key: ModalityTexture(g, bits) for key, g in grids.items()}
        # What the planes follow: the lattices the textures hold (reduced ones where the GPU
        # could not take a grid whole: no more planes than the textures can show).
        self.grids = {key: mod.grid for key, mod in self.modalities.items()}
        StudyTextures.uploads += len(self.modalities)
        self._luts = {}
        self._dummy3d = gpu.types.GPUTexture((1, 1, 1), format="R16F",
                                             data=gpu.types.Buffer("FLOAT", 1, [0.0]))
        self._dummy2d = gpu.types.GPUTexture((1, 1), format="RGBA32F",
                                             data=gpu.types.Buffer("FLOAT", 4, [0.0] * 4))
        self._pre = {}
        # Value ranges for pre-integration, by min and max (no copy), from the full grids: kept
        # here rather than the grids themselves, which a reduced texture must not hold on to.
        self.ranges = {key: preintegration.value_range(g.sanitized()) for key, g in grids.items()}
        self.table_builds = 0

    def preintegrated(self, key: str, style):
        """The modality's pre-integration table for this style, rebuilt only when the
        TF, LUT or window changes (a 256x256 table: no volume upload)."""
        mod = self.modalities[key]
        lo, hi = self.ranges[key]
        style_key = (repr(style), lo, hi)
        cached = self._pre.get(key)
        if cached is None or cached[0] != style_key:
            tab = preintegration.table(style, lo, hi, mod.empty_below).ravel()
            tex = gpu.types.GPUTexture((preintegration.TABLE_SIZE,) * 2, format="RGBA32F",
                                       data=gpu.types.Buffer("FLOAT", tab.size, tab))
            _linear_filtering(tex)
            self._pre[key] = cached = (style_key, tex)
            self.table_builds += 1
        return cached[1], (lo, hi)

    def visible_box(self, params):
        """World box where some modality with a nonzero fusion weight can show (the union
        of bricks.visible_box), or None: the planes need not go anywhere else."""
        shares, styles = params.shares(), params.styles()
        boxes = [bricks.visible_box(self.grids[key], mod.brick_ranges, styles[key])
                 for key, mod in self.modalities.items() if key in styles and shares[key] > 0]
        boxes = [b for b in boxes if b is not None]
        if not boxes:
            return None
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def lh(self, key: str):
        """The (FL, FH) textures of a classified modality, uploaded the first time LH
        regions are drawn; None when the study has no FL/FH for it."""
        if key not in self.lh_grids:
            return None
        if key not in self._lh:
            factors = self.modalities[key].reduction if key in self.modalities else None
            self._lh[key] = tuple(ModalityTexture(g, LH_BITS, factors) for g in self.lh_grids[key])
            StudyTextures.uploads += 2
        return self._lh[key]

    def lut(self, name: str) -> LutTexture:
        if name not in LUTS:
            raise InputError(f"unknown lookup table {name!r}")
        if name not in self._luts:
            self._luts[name] = LutTexture(name)
        return self._luts[name]

    @property
    def texture_bytes(self) -> int:
        return (sum(m.bytes for m in self.modalities.values())
                + sum(t.bytes for pair in self._lh.values() for t in pair))

    def summary(self) -> str:
        """One line for the panel: texture memory, and any grid reduced to fit the GPU."""
        parts = [f"GPU textures {self.texture_bytes / 2 ** 20:.1f} MB"]
        for key, mod in self.modalities.items():
            if mod.reduction != (1, 1, 1):
                f = "x".join(map(str, mod.reduction))
                parts.append(f"{key.upper()} reduced {f} to {'x'.join(map(str, mod.size))} "
                             f"(from {'x'.join(map(str, mod.full_shape))}) for the GPU")
        return "; ".join(parts)


# ---------------------------------------------------------------- drawing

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


def _matrix(m) -> "mathutils.Matrix":
    from mathutils import Matrix
    return Matrix([list(map(float, row)) for row in np.asarray(m, float)])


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
    return next((k for k, style in params.styles().items() if style.regions and textures.lh(k)), None)


def frame_quality(textures: "StudyTextures", params, q) -> slicing.Quality:
    """The quality a frame is drawn at: LH regions need LH_PLANES_FACTOR times the planes."""
    q = slicing.quality(q)
    return slicing.lh_quality(q) if lh_key_of(textures, params) else q


def draw_slices(textures: StudyTextures, params, view: View, q="full", clip=None, spacing_m=None,
                preintegrate=False, occluders=()):
    """Draw the planes into the bound framebuffer (premultiplied, back to front), behind
    the occluders' depth (drawn first: (batch, 4x4 world matrix) pairs, see
    occluder_batches). `q` is used as given (see frame_quality). Returns the slicing plan
    (plane count and spacing) for reports."""
    frame = SliceFrame(textures, params, view, q, clip, spacing_m, preintegrate, occluders)
    frame.draw(0, frame.plan.planes)
    return frame.plan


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
        styles = params.styles()
        lh_key = lh_key_of(textures, params)
        lh_slot = LH_SLOTS.get(lh_key, 0)
        preintegrate = preintegrate and not lh_slot   # LH regions are not pre-integrated
        self.shader = _shader(preintegrate, lh_slot)
        self.samplers = samplers = []
        u = {}
        if lh_slot:
            _set_lh_regions(samplers, u, textures.lh(lh_key), styles[lh_key].regions)
        for key in KEYS:
            tex = textures.modalities.get(key) if key in styles else None
            style = styles.get(key, params.ct)   # an image the study lacks: its slot draws nothing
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


# ---------------------------------------------------------------- occluders

_DEPTH_VERTEX = """
void main()
{
  gl_Position = ModelViewProjectionMatrix * vec4(pos, 1.0);
}
"""
_DEPTH_FRAGMENT = """
void main()
{
  fragColor = vec4(0.0);
}
"""


def _depth_shader():
    if "depth" not in _shader_cache:
        info = gpu.types.GPUShaderCreateInfo()
        info.vertex_in(0, "VEC3", "pos")
        info.push_constant("MAT4", "ModelViewProjectionMatrix")
        info.fragment_out(0, "VEC4", "fragColor")
        info.vertex_source(_DEPTH_VERTEX)
        info.fragment_source(_DEPTH_FRAGMENT)
        _shader_cache["depth"] = gpu.shader.create_from_info(info)
    return _shader_cache["depth"]


def _draw_occluder_depth(occluders, view_projection):
    """The occluding meshes' depth into the bound framebuffer (no colour), so that the
    planes behind them fail the depth test: a mesh in front hides the study, and opaque
    tissue in front of a mesh hides the mesh (the planes composite over it)."""
    shader = _depth_shader()
    shader.bind()
    gpu.state.color_mask_set(False, False, False, False)
    gpu.state.depth_test_set("LESS_EQUAL")
    gpu.state.depth_mask_set(True)
    for batch, matrix in occluders:
        shader.uniform_float("ModelViewProjectionMatrix", _matrix(view_projection @ np.asarray(matrix, float)))
        batch.draw(shader)
    gpu.state.color_mask_set(True, True, True, True)
    gpu.state.depth_mask_set(False)


OCCLUDER_TYPES = ("MESH", "CURVE", "SURFACE", "META", "FONT")
_occluder_cache: dict = {}   # object name -> ((data name, evaluated bounds), batch)


def occluder_batches(context, studies) -> list:
    """(batch, world matrix) of every visible object drawn solid in this viewport, other
    than the studies: what can hide the study or be hidden by it. None in wireframe
    shading or X-ray, where Blender draws meshes see-through."""
    space = context.space_data
    shading = getattr(space, "shading", None)
    if shading is not None and (shading.type == "WIREFRAME" or shading.show_xray):
        return []
    names = {o.name for o in studies}
    depsgraph = context.evaluated_depsgraph_get()
    from .study import world_box
    box = world_box(studies)
    out = []
    for obj in context.visible_objects:
        if obj.type not in OCCLUDER_TYPES or obj.name in names or obj.display_type in ("WIRE", "BOUNDS"):
            continue
        evaluated = obj.evaluated_get(depsgraph)
        if box is not None and _encloses(evaluated, *box):
            continue    # a room or a default cube around the study: it must not hide it
        # The data's name and the evaluated bounds: a modifier's output can change with no
        # geometry update reported (a segment surface meshed once its mask grid has loaded).
        signature = (obj.data.name if obj.data is not None else "",
                     tuple(round(v, 7) for corner in evaluated.bound_box for v in corner))
        cached = _occluder_cache.get(obj.name)
        if cached is None or cached[0] != signature:
            cached = _occluder_cache[obj.name] = (signature, _mesh_batch(evaluated))
        if cached[1] is not None:
            out.append((cached[1], np.array(obj.matrix_world)))
    return out


def _encloses(obj_eval, lo, hi) -> bool:
    """Whether the object's bounds (world) hold the whole box [lo, hi]."""
    m = np.array(obj_eval.matrix_world)
    pts = np.array([(m @ np.array([*c, 1.0]))[:3] for c in obj_eval.bound_box])
    return bool(np.all(pts.min(axis=0) <= lo) and np.all(pts.max(axis=0) >= hi))


def _mesh_batch(obj_eval):
    """The evaluated object's triangles as a depth-only batch (None if it has none)."""
    try:
        mesh = obj_eval.to_mesh()
    except RuntimeError:
        return None
    try:
        mesh.calc_loop_triangles()
        if not len(mesh.loop_triangles):
            return None
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        tri = np.empty(len(mesh.loop_triangles) * 3, np.int32)
        mesh.loop_triangles.foreach_get("vertices", tri)
    finally:
        obj_eval.to_mesh_clear()
    return batch_for_shader(_depth_shader(), "TRIS", {"pos": co.reshape(-1, 3)}, indices=tri.reshape(-1, 3))


@bpy.app.handlers.persistent
def _forget_changed_geometry(scene, depsgraph):
    """depsgraph_update_post handler: drop the batches of objects whose geometry changed."""
    for update in depsgraph.updates:
        if update.is_updated_geometry and isinstance(update.id, bpy.types.Object):
            _occluder_cache.pop(update.id.name, None)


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


# ---------------------------------------------------------------- study cache

_study_cache: dict = {}


def texture_summary(obj) -> str | None:
    """The panel's line on the study's GPU textures, once they are uploaded."""
    cached = _study_cache.get(obj.name)
    return cached[1].summary() if cached is not None else None


def study_textures(obj, bits: str = "16") -> StudyTextures:
    """The study's textures, uploaded once per VDB file, object transform and bit depth."""
    from .study import study_grids
    key = (obj.name, bpy.path.abspath(obj.data.filepath), bits,
           tuple(round(v, 9) for row in obj.matrix_world for v in row))
    cached = _study_cache.get(obj.name)
    if cached is not None and cached[0] == key:
        return cached[1]
    ensure_gpu()
    from .study import lh_grids
    all_grids = study_grids(obj)
    grids = {k: g for k, g in all_grids.items() if k in KEYS}
    textures = StudyTextures(grids, bits, lh_grids(all_grids))
    _study_cache[obj.name] = (key, textures)
    return textures


def clear_cache():
    _study_cache.clear()
    _shader_cache.clear()
    _occluder_cache.clear()
    _state["interactive"].clear()   # their frames hold the textures and shaders dropped here
    _state["refined"].clear()


def render_object(scene, obj, size=None, q="full", bits="16"):
    """The preview of a study object from the scene camera, as a reference-like array."""
    from .study import camera_model
    bpy.context.view_layer.update()
    cam = camera_model(scene, size=size)
    p = obj.petct
    return render_array(study_textures(obj, bits), p.to_params(), cam, q, **_draw_options(obj))


def _draw_options(obj) -> dict:
    """The study's clipping and pre-integration settings as draw_slices keywords."""
    from .study import clip_of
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


# ---------------------------------------------------------------- viewport handler

INTERACTION_SETTLE_S = 0.25   # a view unchanged this long is "still": draw at full quality
_handle = None
# Per viewport region and study: the last view key and when it changed (two viewports of
# one study each refine on their own); the viewport targets; the measured fragment rate.
# One fragment rate per quality: a small interactive frame's fixed costs would make a full
# frame look dearer than it is.
# The frames drawn per slot: "interactive" (key, target) and "refined" (_Refinement);
# "last_frame" is the last frame finished, "last_redraw" what the last redraw did.
_state = {"views": {}, "timer": False, "step_timer": False, "steps_in_timer": True, "targets": {},
          "interactive": {}, "refined": {},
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
    from .bundled import missing_modules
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
        frame = SliceFrame(job.textures, job.params, job.view, q, occluders=job.occluders, **job.options)
    return _Refinement(job.key, target, frame, q)


def _record_frame(quality: str, planes: int, size, seconds: float, steps: int):
    rates = _state["rates"]
    _state["last_frame"] = {"quality": quality, "planes": planes, "size": size, "seconds": seconds,
                            "steps": steps, "seconds_per_fragment": rates["full"].seconds_per_fragment,
                            "done_at": time.monotonic()}
    _state["last_redraw"] = {"kind": "draw", "quality": quality, "seconds": seconds}


_COMPOSITE_VERTEX = """
void main()
{
  uv = pos;
  gl_Position = vec4(pos * 2.0 - 1.0, 0.0, 1.0);
}
"""
_COMPOSITE_FRAGMENT = """
void main()
{
  /* Premultiplied scene-linear RGBA, written as it is: the viewport's overlay framebuffer
   * is sRGB, so the hardware blends in linear and encodes with the sRGB curve, as
   * `render --engine preview` encodes its PNG (Blender's built-in image shader would
   * decode the texture as sRGB first and show it too dark). */
  vec4 c = texture(image, uv);
  fragColor = vec4(max(c.rgb, vec3(0.0)), clamp(c.a, 0.0, 1.0));
}
"""


def _composite_shader():
    if "composite" not in _shader_cache:
        iface = gpu.types.GPUStageInterfaceInfo("petct_composite_iface")
        iface.smooth("VEC2", "uv")
        info = gpu.types.GPUShaderCreateInfo()
        info.vertex_in(0, "VEC2", "pos")
        info.vertex_out(iface)
        info.sampler(0, "FLOAT_2D", "image")
        info.fragment_out(0, "VEC4", "fragColor")
        info.vertex_source(_COMPOSITE_VERTEX)
        info.fragment_source(_COMPOSITE_FRAGMENT)
        shader = gpu.shader.create_from_info(info)
        quad = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], np.float32)
        _shader_cache["composite"] = (shader, batch_for_shader(shader, "TRIS", {"pos": quad}))
    return _shader_cache["composite"]


def composite(texture, width: int, height: int):
    """The frame (premultiplied linear RGBA, any resolution: filtered up) over the whole
    region: over black exactly what an offscreen render writes."""
    shader, batch = _composite_shader()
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
    clear_cache()
    for target in _state["targets"].values():
        target.free()
    _state["targets"].clear()
    _state["views"].clear()
    _state.update(timer=False, step_timer=False, last_frame={}, last_redraw={})


def is_registered() -> bool:
    return _handle is not None
