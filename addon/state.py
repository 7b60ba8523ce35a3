"""Adapters between a study object and the core's records that every layer reads (the
material, the preview, the renderers, the panel): one definition each, below the study
module and the node groups, so neither needs the other for them."""
import numpy as np


def clip_of(obj):
    """The study's cutaway (core/clipping.Clip, None when nothing is cut) from its
    properties, the box of its voxel centres in object space (from its index maps, as the
    material has it) and the object's matrix."""
    from .core import clipping
    p = obj.petct
    box = clipping.object_box(p.index_maps())
    if box is None:
        return None
    return clipping.study_clip(box[0], box[1], np.array(obj.matrix_world), tuple(p.clip_min),
                               tuple(p.clip_max), p.use_clip_plane, tuple(p.clip_plane_normal),
                               p.clip_plane_offset)
