"""The preview's GPU programs (GLSL in addon/render/shaders/): the slice shader in its variants, the
occluders' depth shader and the composite; each built once per session (caches "preview
programs"), with the core's constants as defines and the uniform block's layout from the
modality records."""
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...host import caches
from .. import shaders
from ...core import preintegration
from ...core.modality import KEYS
from ...core.transfer import ALPHA_CLAMP, MAX_LH_REGIONS, WIDTH_EPS

LUT_TEXELS = 1024          # piecewise-linear tables resampled finely enough (error < 1e-3)
LH_SLOTS = {k: n + 1 for n, k in enumerate(KEYS)}   # a modality's LH slot: its place from 1
_programs = caches.cache("preview programs", session=True)   # see host/caches.py


def _matrix(m):
    """A numpy 4x4 as the mathutils.Matrix a uniform takes."""
    from mathutils import Matrix
    return Matrix([list(map(float, row)) for row in np.asarray(m, float)])

# The uniform block: only vec4 and mat4 members, so std140 packs them with no padding.
UBO_MATRICES = (*(f"{k}IndexFromWorld" for k in KEYS), "objectFromWorld")
UBO_VECTORS = (*(f"{k}{name}" for name in ("Size", "Spike", "AmpWindow", "Decode", "Pre") for k in KEYS),
               "camPos", "viewDir", "fusion", "shares", "clipLo", "clipHi", "clipPlane")
# Then the LH regions: (FL low, FL high, FH low, FH high) and (colour, opacity) per slot.
UBO_ARRAYS = ("lhBox", "lhColour")
_UBO_SOURCE = "struct PetctSliceParams {\n%s};\n" % "".join(
    [f"  mat4 {n};\n" for n in UBO_MATRICES] + [f"  vec4 {n};\n" for n in UBO_VECTORS]
    + [f"  vec4 {n}[{MAX_LH_REGIONS}];\n" for n in UBO_ARRAYS])



def _with_modality_blocks(name: str, markers: dict) -> str:
    """shaders/NAME with, at each marker line, one block of its template per image modality
    (KEYS order: {k} its key, {slot} its LH slot, {channel} its share's channel of P.shares);
    a #line after each block keeps the file's own line numbers for the rest."""
    lines = shaders.source(name).split("\n")
    for marker, template in markers.items():
        at = next(n for n, line in enumerate(lines) if line.strip() == marker)
        lines[at] = "".join(shaders.source(template).format(k=k, slot=n + 1, channel="xyzw"[n])
                            for n, k in enumerate(KEYS)) + f"\n#line {at + 2}"
    return "\n".join(lines)


def _slice_fragment() -> str:
    """slice.frag.glsl with one block of slice_modality.glsl per modality at FUSE_MODALITIES."""
    return _with_modality_blocks("slice.frag.glsl", {"FUSE_MODALITIES": "slice_modality.glsl"})


def slice_shader(preintegrate: bool = False, lh_slot: int = 0):
    """The slice shader, built once per session and variant (create_from_info works on
    every backend). The pre-integrated and LH variants are separate programs, so the plain
    one pays nothing for them. lh_slot: 0 none, else LH_SLOTS of the modality classified
    by LH regions."""
    key = ("preintegrated" if preintegrate else "plain", lh_slot)
    if key in _programs:
        return _programs[key]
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
    shader = shaders.create(info, {"vertex": "slice.vert.glsl",
                                   "fragment": ["volume_common.glsl", ("slice.frag.glsl", _slice_fragment())]})
    _programs[key] = shader
    return shader


PROJECTION_CODES = {"mip": 1, "minip": 2, "mean": 3}   # project.frag.glsl's PROJECTION_*
PROJECT_MAX_SAMPLES = 16384   # a ray's samples at most (a 0.6 m ray at the finest step of 0.25 mm voxels: 2400)
PROJECT_ON_EDGE_VOXELS = 1e-3  # float32 positions: a sample on a face still counts (reference: 1e-9)
PROJECT_ON_EXIT_STEPS = 1e-3


def _project_fragment() -> str:
    """project.frag.glsl with each modality's interval, sample and colour blocks."""
    return _with_modality_blocks("project.frag.glsl", {"PROJECT_INTERVALS": "project_interval.glsl",
                                                      "PROJECT_SAMPLES": "project_sample.glsl",
                                                      "PROJECT_COLOURS": "project_colour.glsl"})


def projection_shader(projection: str):
    """The projection pass of one kind (mip, minip, mean): a full-screen triangle pair whose
    fragments march their rays (project.frag.glsl), built once per session and kind."""
    key = ("projection", projection)
    if key in _programs:
        return _programs[key]
    iface = gpu.types.GPUStageInterfaceInfo("petct_project_iface")
    iface.smooth("VEC2", "ndc")
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC2", "pos")
    info.vertex_out(iface)
    info.push_constant("MAT4", "WorldFromClip")
    info.typedef_source(_UBO_SOURCE)
    info.uniform_buf(0, "PetctSliceParams", "P")
    for n, k in enumerate(KEYS):
        info.sampler(2 * n, "FLOAT_3D", f"{k}Volume")
        info.sampler(2 * n + 1, "FLOAT_2D", f"{k}Lut")
    info.define("PROJECTION", str(PROJECTION_CODES[projection]))
    info.define("MAX_SAMPLES", str(PROJECT_MAX_SAMPLES))
    info.define("ON_EDGE_VOXELS", f"{PROJECT_ON_EDGE_VOXELS:.9e}")
    info.define("ON_EXIT_STEPS", f"{PROJECT_ON_EXIT_STEPS:.9e}")
    info.define("WIDTH_EPS", f"{WIDTH_EPS:.9e}")
    info.define("LUT_TEXELS", f"{float(LUT_TEXELS):.1f}")
    info.fragment_out(0, "VEC4", "fragColor")
    shader = shaders.create(info, {"vertex": "project.vert.glsl",
                                   "fragment": ["volume_common.glsl", ("project.frag.glsl", _project_fragment())]})
    _programs[key] = shader
    return shader


# The projection pass's full-screen triangles (clip space). Its batch is made at each draw, as
# the slices' are: a batch kept from one GPU context draws nothing in another.
FULL_SCREEN = np.array([[-1, -1], [1, -1], [1, 1], [-1, -1], [1, 1], [-1, 1]], np.float32)


def depth_shader():
    if "depth" not in _programs:
        info = gpu.types.GPUShaderCreateInfo()
        info.vertex_in(0, "VEC3", "pos")
        info.push_constant("MAT4", "ModelViewProjectionMatrix")
        info.fragment_out(0, "VEC4", "fragColor")
        _programs["depth"] = shaders.create(info, {"vertex": "depth.vert.glsl", "fragment": "depth.frag.glsl"})
    return _programs["depth"]


def composite_shader():
    if "composite" not in _programs:
        iface = gpu.types.GPUStageInterfaceInfo("petct_composite_iface")
        iface.smooth("VEC2", "uv")
        info = gpu.types.GPUShaderCreateInfo()
        info.vertex_in(0, "VEC2", "pos")
        info.vertex_out(iface)
        info.sampler(0, "FLOAT_2D", "image")
        info.fragment_out(0, "VEC4", "fragColor")
        shader = shaders.create(info, {"vertex": "composite.vert.glsl", "fragment": "composite.frag.glsl"})
        quad = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], np.float32)
        _programs["composite"] = (shader, batch_for_shader(shader, "TRIS", {"pos": quad}))
    return _programs["composite"]
