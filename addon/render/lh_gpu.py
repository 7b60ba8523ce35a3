"""LH tracking on the GPU: core/lh.py's Heun tracks as a compute shader, one invocation
per boundary voxel of a slab (the seeds, compacted: inner voxels cost nothing), through
Blender's `gpu` module (a real GPU, or llvmpipe's JIT-compiled threads where there is none).

The shader is the numpy reference (lh.track) line for line in float32: the same packed
field (gradient and value, trilinear by texelFetch so that no GPU's fixed-point filter
weights enter), the same step, stop rules and clamping. core/lh.py decides which voxels
are boundary voxels and streams the slabs; this module only tracks them. The tests compare
it with the numpy tracker voxel by voxel.
"""
from __future__ import annotations

import numpy as np

from ..core import grid as grid_limits
from ..core.jobs import on_main_thread

LOCAL_INVOCATIONS = 64      # a 1D work group over the seeds
MAX_GROUPS_X = 65535        # the work group count OpenGL guarantees per dimension

# The tracker itself: addon/render/shaders/lh_track.comp.glsl (read and built once, _track_shader).

_shader = None


def _track_shader():
    global _shader
    if _shader is None:
        import gpu
        info = gpu.types.GPUShaderCreateInfo()
        info.local_group_size(LOCAL_INVOCATIONS, 1, 1)
        info.sampler(0, "FLOAT_3D", "field")
        info.sampler(1, "FLOAT_2D", "seeds")
        info.image(0, "RG32F", "FLOAT_2D", "flfh", qualifiers={"WRITE"})
        info.push_constant("VEC3", "spacing")
        info.push_constant("FLOAT", "epsilon")
        info.push_constant("FLOAT", "stepMm")
        info.push_constant("INT", "maxSteps")
        info.push_constant("IVEC3", "shape")
        info.push_constant("INT", "coreOffset")
        info.push_constant("INT", "origin")
        info.push_constant("INT", "seedCount")
        info.push_constant("INT", "texelRow")
        info.push_constant("INT", "rowInvocations")
        from . import shaders
        _shader = shaders.create(info, {"compute": "lh_track.comp.glsl"})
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
    no transposed copy (the shader swaps the coordinates). An array that begins a Buffer of
    FieldBuffers is handed over as it is; any other is copied once."""
    import gpu
    nx, ny, nz = array.shape[:3]
    buffer = FieldBuffers.owner(array)
    if buffer is None:
        flat = np.ascontiguousarray(array, dtype=np.float32).reshape(-1)
        buffer = gpu.types.Buffer("FLOAT", flat.size, flat)
    return gpu.types.GPUTexture((nz, ny, nx), format=fmt, data=buffer)


def _texel_rows(count: int) -> tuple[int, int]:
    """(texels per row, rows) of a 2D texture holding `count` texels within the limit."""
    import gpu
    width = max(1, min(count, gpu.capabilities.max_texture_size_get()))
    return width, -(-count // width)


class FieldBuffers:
    """The LH field windows' memory as gpu.types.Buffer objects (numpy views of them), so a
    window goes to its texture without a copy of a few hundred MB per slab. The views keep
    their Buffer alive (numpy's base), and nothing else does."""

    @staticmethod
    def allocate(n: int) -> np.ndarray:
        import gpu
        from .preview import buffer_array
        return buffer_array(gpu.types.Buffer("FLOAT", n)).reshape(-1)

    @staticmethod
    def owner(array: np.ndarray):
        """The Buffer whose memory `array` (C-contiguous float32) begins, else None."""
        import gpu
        if array.dtype != np.float32 or not array.flags.c_contiguous:
            return None
        base, start = array, array.ctypes.data
        while isinstance(base, np.ndarray) and base.base is not None:
            base = base.base
            exporter = base.obj if isinstance(base, memoryview) else base   # numpy's view of a Buffer
            if isinstance(exporter, gpu.types.Buffer):
                root = np.asarray(exporter)
                fits = root.ctypes.data == start and array.size <= root.size
                return exporter if fits else None
        return None


class GPUTracker:
    """lh.classify's tracker on the GPU (the same call as lh.NumpyTracker)."""
    device = "gpu"

    allocate_field = staticmethod(FieldBuffers.allocate)   # lh._FieldWindow's memory

    def fits(self, field_shape, seed_count: int) -> bool:
        """Whether the slab's field fits a 3D texture and its seeds the 2D texture limit."""
        import gpu
        _, rows = _texel_rows(max(seed_count, 1))
        return max(field_shape) <= grid_limits.MAX_3D_TEXELS and rows <= gpu.capabilities.max_texture_size_get()

    copies_field = True   # the window goes into a texture first: lh.classify may then reuse it

    def __call__(self, field, boundary, z0: int, spacing_mm, epsilon: float, settings, progress=None,
                 released=None, origin: int = 0):
        """As lh.NumpyTracker; `released()` is called once the field is in the GPU's texture
        (the window's memory is free again). `origin`: the window's first slice in the
        volume (the shader's positions are the volume's)."""
        from ..core.lh import NumpyTracker
        seeds = np.flatnonzero(boundary)
        if not self.fits(field.shape[:3], len(seeds)):   # beyond the texture limits: the reference
            return NumpyTracker()(field, boundary, z0, spacing_mm, epsilon, settings, progress, origin=origin)
        if not len(seeds):
            return np.zeros(0, np.float32), np.zeros(0, np.float32)
        low, high = on_main_thread(lambda: self._track(field, boundary.shape, seeds, z0, spacing_mm,
                                                       epsilon, settings, released, origin))
        return np.array(low, np.float32), np.array(high, np.float32)

    def _track(self, field, core_shape, seeds, z0, spacing_mm, epsilon, settings, released=None, origin=0):
        """FL and FH of the seeds (flat indices into the core slab), tracked on the GPU."""
        import gpu
        shader = _track_shader()
        field_tex = _upload(field, "RGBA32F")
        if released is not None:
            released()
        width, rows = _texel_rows(len(seeds))
        nz = core_shape[2]
        seed_texels = np.zeros((rows * width, 2), np.float32)
        seed_texels[:len(seeds), 0] = seeds // nz          # i * ny + j
        seed_texels[:len(seeds), 1] = seeds % nz
        seed_tex = gpu.types.GPUTexture((width, rows), format="RG32F",
                                        data=gpu.types.Buffer("FLOAT", seed_texels.size, seed_texels.reshape(-1)))
        out = gpu.types.GPUTexture((width, rows), format="RG32F")
        shader.bind()
        shader.uniform_sampler("field", field_tex)
        shader.uniform_sampler("seeds", seed_tex)
        shader.image("flfh", out)
        shader.uniform_float("spacing", [float(s) for s in spacing_mm])
        shader.uniform_float("epsilon", float(epsilon))
        shader.uniform_float("stepMm", float(settings.step_mm))
        shader.uniform_int("maxSteps", int(settings.max_steps))
        shader.uniform_int("shape", [int(n) for n in field.shape[:3]])
        shader.uniform_int("coreOffset", int(z0))
        shader.uniform_int("origin", int(origin))
        shader.uniform_int("seedCount", len(seeds))
        shader.uniform_int("texelRow", width)
        groups = -(-len(seeds) // LOCAL_INVOCATIONS)
        groups_x = min(groups, MAX_GROUPS_X)
        shader.uniform_int("rowInvocations", groups_x * LOCAL_INVOCATIONS)
        gpu.compute.dispatch(shader, groups_x, -(-groups // groups_x), 1)
        from .preview import buffer_array
        result = buffer_array(out.read()).reshape(-1, 2)[:len(seeds)]
        _unbind(shader)
        return result[:, 0], result[:, 1]


def _unbind(shader):
    """Bind 1-texel textures in the slab's place and dispatch no work: the driver keeps a
    bound texture alive after its last Python reference goes, until the next dispatch binds
    another (on llvmpipe the slab's field, 272 MB of host memory for a 512x512 CT, stayed
    while the next slab's filters ran)."""
    import gpu
    shader.bind()
    shader.uniform_sampler("field", gpu.types.GPUTexture((1, 1, 1), format="RGBA32F"))
    shader.uniform_sampler("seeds", gpu.types.GPUTexture((1, 1), format="RG32F"))
    shader.image("flfh", gpu.types.GPUTexture((1, 1), format="RG32F"))
    shader.uniform_int("seedCount", 0)
    gpu.compute.dispatch(shader, 1, 1, 1)


def tracker(device: str = "auto"):
    """The tracker for lh.classify: "gpu", "cpu" (the numpy reference) or "auto" (the GPU
    where this Blender has one that fits, else numpy). Returns (tracker or None, why not GPU)."""
    if device == "cpu":
        return None, "cpu requested"
    why = available()
    if why is not None:
        if device == "gpu":
            from ..core.errors import InputError
            raise InputError(f"LH on the GPU: {why}")
        return None, why
    return GPUTracker(), None
