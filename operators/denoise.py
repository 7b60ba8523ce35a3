"""Denoise one modality of the active study into a new grid (the original is kept)."""
import bpy
from bpy.props import EnumProperty, FloatProperty

from ..addon.core.modality import enum_items as _modality_items

from .common import JobOperator
from ..addon import commands
from ..addon.scene import study

METHOD_ITEMS = [
    ("mlp", "Patch MLP", "Patch multilayer perceptron (Burger et al. 2012), numpy inference"),
    ("diffusion", "Anisotropic Diffusion", "Perona-Malik in 3D, spacing-aware"),
    ("gaussian", "Gaussian", "Separable Gaussian, one voxel"),
    ("nlm", "Non-local Means", "scikit-image (needs scikit-image installed)"),
    ("tv", "Total Variation", "scikit-image Chambolle (needs scikit-image installed)"),
    ("bilateral", "Bilateral", "scikit-image (needs scikit-image installed)"),
    ("wavelet", "Wavelet", "scikit-image BayesShrink (needs scikit-image installed)"),
]


class PETCT_OT_denoise(JobOperator, bpy.types.Operator):
    """Add a denoised copy of a modality as grid <modality>_denoised; LH classification then reads it (Esc cancels)"""
    bl_idname = "petct.denoise"
    bl_label = "Denoise"
    what = "Denoising"

    method: EnumProperty(name="Method", default="mlp", items=METHOD_ITEMS)
    modality: EnumProperty(name="Modality", default="ct", items=_modality_items())
    noise_sd: FloatProperty(name="Noise SD", default=0.0, min=0.0,
                            description="Noise standard deviation in the modality's units (0: estimate)")

    def prepare(self, context):
        grid = study.require_grid(study.study_grids(context.active_object), self.modality)
        method = self.method
        sd = self.noise_sd or None
        return lambda progress: commands.denoise_grid(grid, method, sd, progress)

    def apply(self, context, result):
        obj = context.active_object
        values, sd = result
        record = commands.apply_denoised(obj, self.modality, self.method, values, sd,
                                         bpy.path.abspath(obj.data.filepath))
        self.report({"INFO"}, f"added grid {record['grid']} ({self.method}, noise sd {sd:.3g})")
        return {"FINISHED"}
