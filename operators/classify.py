"""LH classification of the active study, with its histogram shown as a Blender image.

From the UI the classification runs in a worker thread with progress; Esc cancels and
leaves the study as it was (operators/common.py JobOperator).
"""
import os

import bpy
from bpy.props import EnumProperty, IntProperty

from ..addon.core.lh import METHODS as LH_METHODS
from ..addon.core.modality import enum_items as _modality_items
from ..addon.core.transfer import MAX_LH_REGIONS
from ..nodes.material import drive_lh_regions

from .common import JobOperator, StudyOperator
from ..addon import commands
from ..addon.render import lh_gpu
from ..addon.scene import study


class PETCT_OT_classify_lh(JobOperator, bpy.types.Operator):
    """Find boundaries by LH histogram (FL/FH along the gradient) and propose a 2D transfer function (Esc cancels)"""
    bl_idname = "petct.classify_lh"
    bl_label = "Classify (LH)"
    what = "LH classification"

    method: EnumProperty(name="Method", default="region",
                         items=[(k, label, text) for k, (label, text) in LH_METHODS.items()])
    modality: EnumProperty(name="Modality", default="ct", items=_modality_items())
    depth_groups: IntProperty(name="Depth Groups", min=1, max=16, default=1)

    def _paths(self, obj):
        vdb_path = bpy.path.abspath(obj.data.filepath)
        return vdb_path, os.path.splitext(vdb_path)[0] + f"_lh_{self.modality}.png"

    def prepare(self, context):
        obj = context.active_object
        grid = commands.lh_input_grid(study.study_grids(obj), self.method, self.modality)  # main thread
        method, groups = self.method, self.depth_groups
        tracker, _ = lh_gpu.tracker("auto")   # its GPU work comes back to this thread (JobOperator)
        return lambda progress: commands.classify_grids(grid, method, groups, progress, tracker)

    def apply(self, context, computed):
        obj = context.active_object
        vdb_path, image_path = self._paths(obj)
        record = commands.apply_classification(obj, self.modality, self.method, computed, vdb_path, image_path)
        name = os.path.basename(image_path)
        image = bpy.data.images.get(name)
        if image is None:
            image = bpy.data.images.load(image_path)
        else:
            image.reload()
        obj.petct.lh_image = image   # the panel shows it
        n = sum(1 for r in record["regions"] if r["kind"] == "boundary")
        self.report({"INFO"}, f"LH: {record['boundary_fraction']:.1%} boundary voxels "
                              f"(tracked on the {record['tracked_on'].upper()}), "
                              f"{n} boundary regions proposed; histogram image {name}")
        return {"FINISHED"}


class _LHRegionEdit(StudyOperator):
    """An edit of the study's LH regions (edit(props) -> an operator result); the material's
    region slots follow it."""

    def execute(self, context):
        result = self.edit(context.active_object.petct)
        if result == {"FINISHED"}:
            drive_lh_regions(context.active_object)
        return result


class PETCT_OT_lh_region_add(_LHRegionEdit, bpy.types.Operator):
    """Add a region to the LH transfer function (a rectangle in FL, FH)"""
    bl_idname = "petct.lh_region_add"
    bl_label = "Add LH Region"

    def edit(self, props):
        if len(props.lh_regions) >= MAX_LH_REGIONS:
            self.report({"ERROR"}, f"at most {MAX_LH_REGIONS} LH regions render")
            return {"CANCELLED"}
        item = props.lh_regions.add()
        mod = getattr(props, props.lh_modality)
        item.fl_lo, item.fl_hi = mod.window_lo, mod.window_hi
        item.fh_lo, item.fh_hi = mod.window_lo, mod.window_hi
        props.lh_active_region = len(props.lh_regions) - 1
        return {"FINISHED"}


class PETCT_OT_lh_region_remove(_LHRegionEdit, bpy.types.Operator):
    """Remove the active LH region"""
    bl_idname = "petct.lh_region_remove"
    bl_label = "Remove LH Region"

    def edit(self, props):
        if not 0 <= props.lh_active_region < len(props.lh_regions):
            return {"CANCELLED"}
        props.lh_regions.remove(props.lh_active_region)
        props.lh_active_region = max(0, min(props.lh_active_region, len(props.lh_regions) - 1))
        return {"FINISHED"}
