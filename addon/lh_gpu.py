"""LH tracking on the GPU: core/lh.py's Heun tracks as a compute shader, one invocation
per voxel of a slab, through Blender's `gpu` module (a real GPU, or llvmpipe's JIT-compiled
threads where there is none).

The shader is the numpy reference (lh.track) line for line in float32: the same packed
field (gradient and value, trilinear by texelFetch so that no GPU's fixed-point filter
weights enter), the same step, stop rules and clamping. core/lh.py decides which voxels
are boundary voxels and streams the slabs; this module only tracks them. The tests compare
it with the numpy tracker voxel by voxel.
"""
from __future__ import annotations

import numpy as np

from .core import grid as grid_limits
from .core.jobs import on_main_thread

LOCAL_SIZE = (8, 8, 4)

_TRACK_SOURCE = """
/* Textures hold the numpy [i][j][k] arrays as they lie in memory (k fastest): texel (k, j, i). */
vec4 fetch(ivec3 c) { return texelFetch(field, c.zyx, 0); }

/* lh.trilinear_packed: clamp to the field, the upper corner index at most shape - 2. */
vec4 trilinear(vec3 p) {
  vec3 q = clamp(p, vec3(0.0), vec3(shape - 1));
  ivec3 i0 = min(ivec3(floor(q)), max(shape - 2, ivec3(0)));
  vec3 f = q - vec3(i0);
  ivec3 i1 = min(i0 + 1, shape - 1);
  vec4 c00 = mix(fetch(ivec3(i0.x, i0.y, i0.z)), fetch(ivec3(i0.x, i0.y, i1.z)), f.z);
  vec4 c01 = mix(fetch(ivec3(i0.x, i1.y, i0.z)), fetch(ivec3(i0.x, i1.y, i1.z)), f.z);
  vec4 c10 = mix(fetch(ivec3(i1.x, i0.y, i0.z)), fetch(ivec3(i1.x, i0.y, i1.z)), f.z);
  vec4 c11 = mix(fetch(ivec3(i1.x, i1.y, i0.z)), fetch(ivec3(i1.x, i1.y, i1.z)), f.z);
  return mix(mix(c00, c01, f.y), mix(c10, c11, f.y), f.x);
}

vec3 velocity(vec4 s, float dir, out float mag) {
  mag = length(s.xyz);
  vec3 unit = mag > 0.0 ? s.xyz / mag : vec3(0.0);
  return dir * unit / spacing;       /* index units per mm of path */
}

float track(vec3 seed, float dir) {
  vec3 pos = seed;
  vec4 here = trilinear(pos);
  float value = here.w;
  float last_mag = -1.0;             /* no previous step yet */
  bool falling = false;              /* |g| has started to fall along the track */
  for (int step = 0; step < maxSteps; step++) {
    float mag, mag2;
    vec3 k1 = velocity(here, dir, mag);
    if (mag < epsilon) break;
    vec3 k2 = velocity(trilinear(pos + stepMm * k1), dir, mag2);
    vec3 p_new = pos + 0.5 * stepMm * (k1 + k2);
    if (any(lessThan(p_new, vec3(0.0))) || any(greaterThan(p_new, vec3(shape - 1)))) break;
    vec4 there = trilinear(p_new);
    if (dir * (there.w - value) <= 0.0) break;     /* monotonic, or the track ends */
    if (falling && mag > last_mag) break;          /* past the plateau between two boundaries */
    if (last_mag >= 0.0 && mag < last_mag) falling = true;
    last_mag = mag;
    pos = p_new;
    value = there.w;
    here = there;
  }
  return value;
}

void main() {
  ivec3 c = ivec3(gl_GlobalInvocationID.zyx);   /* invocations run along k, as the texels lie */
  if (any(greaterThanEqual(c, coreShape))) return;
  ivec3 src = c + ivec3(0, 0, coreOffset);
  float v = fetch(src).w;
  vec2 result = vec2(v);
  if (texelFetch(boundary, c.zyx, 0).r > 0.5) {
    float low = track(vec3(src), -1.0);
    float high = track(vec3(src), 1.0);
    result = vec2(min(low, high), max(low, high));
  }
  /* A 2D result (Blender 4.5 reads back one layer of a 3D texture): j in blocks of jBlock
     columns of k, then rows by i. */
  ivec2 texel = ivec2((c.y % jBlock) * coreShape.z + c.z, c.x * jRows + c.y / jBlock);
  imageStore(flfh, texel, vec4(result, 0.0, 0.0));
}
"""

_shader = None


def _track_shader():
    global _shader
    if _shader is None:
        import gpu
        info = gpu.types.GPUShaderCreateInfo()
        info.local_group_size(*LOCAL_SIZE)
        info.sampler(0, "FLOAT_3D", "field")
        info.sampler(1, "FLOAT_3D", "boundary")
        info.image(0, "RG32F", "FLOAT_2D", "flfh", qualifiers={"WRITE"})
        info.push_constant("VEC3", "spacing")
        info.push_constant("FLOAT", "epsilon")
        info.push_constant("FLOAT", "stepMm")
        info.push_constant("INT", "maxSteps")
        info.push_constant("IVEC3", "shape")
        info.push_constant("IVEC3", "coreShape")
        info.push_constant("INT", "coreOffset")
        info.push_constant("INT", "jBlock")
        info.push_constant("INT", "jRows")
        info.compute_source(_TRACK_SOURCE)
        _shader = gpu.shader.create_from_info(info)
    return _shader


def available() -> str | None:
    """None when this Blender can track on the GPU, else why not (one line)."""
    try:
        from .preview import ensure_gpu
        ensure_gpu()   # Blender 4.5 and later run compute shaders on every backend
    except Exception as e:  # no GPU context in this process
        return f"no GPU context ({e})"
    return None


def _upload(array: np.ndarray, fmt: str):
    """A 3D texture of an [i, j, k(, c)] array as it lies in memory: texel (k, j, i), so
    no transposed copy (the shader swaps the coordinates)."""
    import gpu
    nx, ny, nz = array.shape[:3]
    flat = np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
    return gpu.types.GPUTexture((nz, ny, nx), format=fmt, data=gpu.types.Buffer("FLOAT", flat.size, flat))


def _result_layout(shape) -> tuple[int, int]:
    """(jBlock, jRows) of the 2D result texture for a core slab of `shape`: width
    jBlock * nz, height nx * jRows, within the 2D texture limit."""
    import gpu
    nx, ny, nz = shape
    j_block = max(1, min(ny, gpu.capabilities.max_texture_size_get() // max(nz, 1)))
    return j_block, -(-ny // j_block)


def _read_result(texture, shape, j_block, j_rows) -> np.ndarray:
    """The 2D result texture as an (nx, ny, nz, 2) array."""
    from .preview import buffer_array
    nx, ny, nz = shape
    texels = buffer_array(texture.read()).reshape(nx, j_rows * j_block, nz, 2)
    return texels[:, :ny]


class GPUTracker:
    """lh.classify's tracker on the GPU (the same call as lh.NumpyTracker)."""
    device = "gpu"

    def fits(self, field_shape, core_shape) -> bool:
        """Whether the slab's field fits a 3D texture and its result the 2D texture limit."""
        import gpu
        _, j_rows = _result_layout(core_shape)
        return (max(field_shape) <= grid_limits.MAX_3D_TEXELS
                and core_shape[0] * j_rows <= gpu.capabilities.max_texture_size_get())

    def __call__(self, field, boundary, z0: int, spacing_mm, epsilon: float, settings, progress=None):
        if not self.fits(field.shape[:3], boundary.shape):   # beyond the texture limits: the reference
            from .core.lh import NumpyTracker
            return NumpyTracker()(field, boundary, z0, spacing_mm, epsilon, settings, progress)
        if not boundary.any():
            values = field[:, :, z0:z0 + boundary.shape[2], 3]
            return values.copy(), values.copy()
        return on_main_thread(lambda: self._track(field, boundary, z0, spacing_mm, epsilon, settings))

    def _track(self, field, boundary, z0, spacing_mm, epsilon, settings):
        import gpu
        shader = _track_shader()
        field_tex = _upload(field, "RGBA32F")
        boundary_tex = _upload(boundary.astype(np.float32), "R8")
        j_block, j_rows = _result_layout(boundary.shape)
        nx, _, nz = boundary.shape
        out = gpu.types.GPUTexture((j_block * nz, nx * j_rows), format="RG32F")
        shader.bind()
        shader.uniform_sampler("field", field_tex)
        shader.uniform_sampler("boundary", boundary_tex)
        shader.image("flfh", out)
        shader.uniform_float("spacing", [float(s) for s in spacing_mm])
        shader.uniform_float("epsilon", float(epsilon))
        shader.uniform_float("stepMm", float(settings.step_mm))
        shader.uniform_int("maxSteps", int(settings.max_steps))
        shader.uniform_int("shape", [int(n) for n in field.shape[:3]])
        shader.uniform_int("coreShape", [int(n) for n in boundary.shape])
        shader.uniform_int("coreOffset", int(z0))
        shader.uniform_int("jBlock", j_block)
        shader.uniform_int("jRows", j_rows)
        groups = [-(-int(n) // g) for n, g in zip(boundary.shape[::-1], LOCAL_SIZE)]
        gpu.compute.dispatch(shader, *groups)
        result = _read_result(out, boundary.shape, j_block, j_rows)
        return np.ascontiguousarray(result[..., 0]), np.ascontiguousarray(result[..., 1])


def tracker(device: str = "auto"):
    """The tracker for lh.classify: "gpu", "cpu" (the numpy reference) or "auto" (the GPU
    where this Blender has one that fits, else numpy). Returns (tracker or None, why not GPU)."""
    if device == "cpu":
        return None, "cpu requested"
    why = available()
    if why is not None:
        if device == "gpu":
            from .core.errors import InputError
            raise InputError(f"LH on the GPU: {why}")
        return None, why
    return GPUTracker(), None
