import os

import bpy
from bpy.props import StringProperty

from ..addon.core.errors import InputError


class PETCT_OT_import_study(bpy.types.Operator):
    """Import a CT (and optional PET) DICOM study as one fused Volume object"""
    bl_idname = "petct.import_study"
    bl_label = "Import PET/CT Study"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH", name="CT Folder")
    pet_directory: StringProperty(subtype="DIR_PATH", name="PET Folder")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        from ..addon import study
        from ..addon.core import loaders
        try:
            grids = [loaders.load_volume(self.directory, "ct")[0]]
            if self.pet_directory:
                grids.append(loaders.load_volume(self.pet_directory, "pet")[0])
            blend_dir = bpy.path.abspath("//") or bpy.app.tempdir
            vdb_path = os.path.join(blend_dir, "petct_study.vdb")
            obj = study.create_study_object(grids, vdb_path)
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"imported {', '.join(g.modality for g in grids)} as {obj.name}")
        return {"FINISHED"}
