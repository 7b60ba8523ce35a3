"""Segments in the UI: add a segmentation file, remove a segment, measure, and the value
probe (a modal operator that shows HU and SUV under the cursor in the viewport header)."""
import json
import os

import bpy
from bpy.props import StringProperty
from bpy_extras import view3d_utils

from ..addon.core.errors import InputError
from .common import StudyOperator, reported
from .import_study import source_folders
from ..addon.scene import segmentation
from ..addon.scene.study import is_study
from ..addon.scene.segmentation import ProbeScene
from ..addon.scene.segmentation import probe_text


class PETCT_OT_add_segmentation(StudyOperator, bpy.types.Operator):
    """Add the segments of an RTSTRUCT, DICOM SEG or NIfTI/NRRD label map to the study:
    mask grids in its VDB, a surface each, measured"""
    bl_idname = "petct.add_segmentation"
    bl_label = "Add Segmentation"

    filepath: StringProperty(subtype="FILE_PATH", options={"SKIP_SAVE"})
    filter_glob: StringProperty(default="*.dcm;*.nii;*.nii.gz;*.nrrd;*.nhdr;*", options={"HIDDEN"})

    def invoke(self, context, event):
        folder = source_folders.get(context.active_object.name) or \
            (os.path.dirname(bpy.data.filepath) if bpy.data.filepath else "")
        if folder and not self.filepath:       # where the study came from (this session), else its .blend
            self.filepath = os.path.join(folder, "")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        obj = context.active_object
        try:
            segs, notes = segmentation.read_segments(obj, "ct", paths=[bpy.path.abspath(self.filepath)])
            segmentation.add_segments(obj, segs, bpy.path.abspath(obj.data.filepath))
            segmentation.measure(obj, [s.name for s in segs])
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for line in notes:
            self.report({"INFO"}, line)
        self.report({"INFO"}, f"added {len(segs)} segment(s): {', '.join(s.name for s in segs)}")
        return {"FINISHED"}


class PETCT_OT_add_sphere_voi(StudyOperator, bpy.types.Operator):
    """Add a spherical VOI at the 3D cursor (on the PET lattice), measured like a segment"""
    bl_idname = "petct.add_sphere_voi"
    bl_label = "Sphere VOI at Cursor"

    radius_mm: bpy.props.FloatProperty(name="Radius (mm)", default=10.0, min=0.5, max=500.0)

    def execute(self, context):
        import numpy as np
        obj = context.active_object
        # The cursor in patient space: the study's object space is the VDB's, patient mm.
        to_object = np.linalg.inv(np.array(obj.matrix_world))
        centre_mm = (to_object @ np.array([*context.scene.cursor.location, 1.0]))[:3]
        name = f"sphere {len(obj.petct.segments) + 1}"

        def add():
            seg = segmentation.placed_voi(obj, "sphere", (*centre_mm, self.radius_mm), name)
            segmentation.add_segments(obj, [seg], bpy.path.abspath(obj.data.filepath))
            segmentation.measure(obj, [seg.name])
        return reported(self, add)


class PETCT_OT_remove_segment(StudyOperator, bpy.types.Operator):
    """Remove the active segment: its mask grid, its surface and its measurements"""
    bl_idname = "petct.remove_segment"
    bl_label = "Remove Segment"

    @classmethod
    def poll(cls, context):
        props = context.active_object.petct if super().poll(context) else None
        return props is not None and 0 <= props.active_segment < len(props.segments)

    def execute(self, context):
        obj = context.active_object
        return reported(self, lambda: segmentation.remove_segment(obj, obj.petct.active_segment,
                                                                  bpy.path.abspath(obj.data.filepath)))


class PETCT_OT_measure_segments(StudyOperator, bpy.types.Operator):
    """Measure every segment: SUVmax, SUVmean, SUVpeak, MTV, TLG, HU and volume"""
    bl_idname = "petct.measure_segments"
    bl_label = "Measure"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and len(context.active_object.petct.segments) > 0

    def execute(self, context):
        return reported(self, lambda: segmentation.measure(context.active_object))


class PETCT_OT_probe(bpy.types.Operator):
    """Show HU and SUVbw under the cursor (the first visible sample and the SUV maximum
    along the view ray) in the viewport header; Esc or right-click stops"""
    bl_idname = "petct.probe"
    bl_label = "Probe Values"

    @classmethod
    def poll(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D" and is_study(context.active_object)

    def invoke(self, context, event):
        try:
            self._probe = ProbeScene(context.active_object)
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self._obj_name = context.active_object.name
        self._area = context.area
        context.window_manager.modal_handler_add(self)
        self._update(context, event)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            self._area.header_text_set(None)
            return {"FINISHED"}
        if event.type in {"MOUSEMOVE", "INBETWEEN_MOUSEMOVE"}:
            self._update(context, event)
        return {"PASS_THROUGH"}   # navigation keeps working while probing

    def _update(self, context, event):
        region = next((r for r in self._area.regions if r.type == "WINDOW"
                       and r.x <= event.mouse_x < r.x + r.width and r.y <= event.mouse_y < r.y + r.height), None)
        if region is None or region.data is None:
            return
        obj = bpy.data.objects.get(self._obj_name)
        if obj is None:
            return
        self._probe.params = obj.petct.to_params()     # the TF as it is now
        co = (event.mouse_x - region.x, event.mouse_y - region.y)
        origin = view3d_utils.region_2d_to_origin_3d(region, region.data, co)
        direction = view3d_utils.region_2d_to_vector_3d(region, region.data, co)
        record = self._probe.ray(tuple(origin), tuple(direction))
        record["region_xy"] = list(co)
        context.window_manager.petct_probe = json.dumps(record)
        self._area.header_text_set(probe_text(record))


SEGMENT_OPERATORS = (PETCT_OT_add_segmentation, PETCT_OT_add_sphere_voi, PETCT_OT_remove_segment, PETCT_OT_measure_segments,
                     PETCT_OT_probe)
