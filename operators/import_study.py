import os

import bpy
from bpy.props import StringProperty

from ..addon.core.errors import InputError


class PETCT_OT_import_study(bpy.types.Operator):
    """Import a CT (and optional PET) study as one fused Volume object.
    CT and PET may each be a DICOM folder or file, a NIfTI or a NRRD file"""
    bl_idname = "petct.import_study"
    bl_label = "Import PET/CT Study"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH", name="CT Folder")
    filepath: StringProperty(subtype="FILE_PATH", name="CT File",
                             description="A NIfTI/NRRD/DICOM file instead of a folder")
    pet_directory: StringProperty(subtype="FILE_PATH", name="PET Folder or File")
    ct_series: StringProperty(name="CT Series", description="Series id (or its start); empty: automatic")
    pet_series: StringProperty(name="PET Series", description="Series id (or its start); empty: automatic")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def _ct_path(self):
        if self.filepath and os.path.isfile(bpy.path.abspath(self.filepath)):
            return bpy.path.abspath(self.filepath)
        return bpy.path.abspath(self.directory)

    def execute(self, context):
        from ..addon import study
        from ..addon.core import loaders
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            # Everything is read and checked before the scene or any file is touched.
            ct, notes = loaders.load_volume(self._ct_path(), "ct", self.ct_series or None,
                                            progress=lambda f: wm.progress_update(int(f * 50)))
            grids = [ct]
            if self.pet_directory:
                pet, more = loaders.load_volume(bpy.path.abspath(self.pet_directory), "pet",
                                                self.pet_series or None,
                                                progress=lambda f: wm.progress_update(50 + int(f * 40)))
                grids.append(pet)
                notes += more
            blend_dir = bpy.path.abspath("//") or bpy.app.tempdir
            vdb_path = os.path.join(blend_dir, "petct_study.vdb")
            obj = study.create_study_object(grids, vdb_path)
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        for line in notes:
            self.report({"INFO"}, line)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"imported {', '.join(g.modality for g in grids)} as {obj.name}")
        return {"FINISHED"}
