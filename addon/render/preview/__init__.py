"""Real-time preview: view-aligned slices drawn with the `gpu` module (SPEC 1-6), in rooms by
concern: the GPU programs (`programs`, GLSL in addon/render/shaders/), the study's textures
(`textures`), one frame (`frame`), the scene's meshes as occluders (`occluders`) and the
viewport's draw handler with its refinement (`viewport`).

Used three ways: `render_array` (tests, benchmarks, `render --engine preview`), and the
viewport draw handler (`register` / `unregister`), which draws interactive frames while the
view or a parameter changes and refines the still view to full quality.
"""
from ...host import caches
from .frame import (
    SliceFrame,
    Target,
    View,
    _draw_options,
    buffer_array,
    draw_slices,
    frame_quality,
    lh_key_of,
    render_array,
    render_object,
)
from .programs import LH_SLOTS, LUT_TEXELS
from .textures import (
    BIT_DEPTHS,
    LH_BITS,
    ModalityTexture,
    StudyTextures,
    _study_cache,
    ensure_gpu,
    study_textures,
    texture_summary,
)
from .viewport import (
    INTERACTION_SETTLE_S,
    REFINE_STEP_S,
    _fit_to_time,
    _state,
    composite,
    is_registered,
    last_frame,
    last_redraw,
    register,
    unregister,
)

__all__ = ["SliceFrame", "Target", "View", "buffer_array", "draw_slices", "frame_quality", "lh_key_of",
           "render_array", "render_object", "LH_SLOTS", "LUT_TEXELS", "BIT_DEPTHS", "LH_BITS", "ModalityTexture",
           "StudyTextures", "ensure_gpu", "study_textures", "texture_summary", "INTERACTION_SETTLE_S",
           "REFINE_STEP_S", "composite", "is_registered", "last_frame", "last_redraw", "register", "unregister",
           "clear_cache", "_draw_options", "_fit_to_time", "_state", "_study_cache"]


def clear_cache():
    """Every cache of the preview (programs, textures, occluder batches, finished frames)."""
    caches.clear("preview")
