"""The study on the GPU: one 3D texture per modality at its native resolution (16-bit float,
or 8-bit with a value range; reduced by block means beyond the GPU's limits), the lookup
tables, pre-integration tables and LH grids; uploaded once per VDB file, transform and bit
depth, so TF, LUT and fusion changes upload nothing."""
from __future__ import annotations

import bpy
import gpu
import numpy as np

from ...host import caches
from ...core import bricks, preintegration
from ...core.errors import InputError
from ...core.grid import block_mean, empty_volume, texture_factors, transpose_into
from ...core.modality import KEYS
from ...core.transfer import LUTS, lut_colour
from .programs import LUT_TEXELS
from ...host.engines import blender_id
from ...scene.study import study_grids
from ...scene.study import lh_grids

BIT_DEPTHS = ("16", "8")
LH_BITS = "32"             # FL/FH are compared against region edges: full float, as the reference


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
        shares, styles = params.shares(), params.styles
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


# ---------------------------------------------------------------- the study cache

_study_cache = caches.cache("preview textures")   # object name -> (key, StudyTextures)


def texture_summary(obj) -> str | None:
    """The panel's line on the study's GPU textures, once they are uploaded."""
    cached = _study_cache.get(obj.name)
    return cached[1].summary() if cached is not None else None


def study_textures(obj, bits: str = "16") -> StudyTextures:
    """The study's textures, uploaded once per VDB file, object transform and bit depth."""
    key = (obj.name, bpy.path.abspath(obj.data.filepath), bits,
           tuple(round(v, 9) for row in obj.matrix_world for v in row))
    cached = _study_cache.get(obj.name)
    if cached is not None and cached[0] == key:
        return cached[1]
    ensure_gpu()
    all_grids = study_grids(obj)
    grids = {k: g for k, g in all_grids.items() if k in KEYS}
    textures = StudyTextures(grids, bits, lh_grids(all_grids))
    _study_cache[obj.name] = (key, textures)
    return textures
