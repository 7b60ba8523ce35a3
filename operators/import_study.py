"""Import a study from the UI: the file browser (or a file dropped on the viewport), the
series choice, progress in the status bar, Esc cancels. The reading is commands.import_steps,
the CLI's own path, run a few slices per timer tick; the study then goes into the user's
scene through commands.add_study."""
import os
import time

import bpy
from bpy.props import CollectionProperty, EnumProperty, StringProperty

from ..addon.core.errors import InputError

_series_cache: dict[str, list] = {}
DICOM_SUFFIXES = (".dcm", ".ima")


def _series_items(self, context):
    """Series found in the chosen CT folder, for the file browser's sidebar (cached per folder)."""
    folder = bpy.path.abspath(self.directory or "")
    if folder not in _series_cache:
        from ..addon.core import loaders
        try:
            found = loaders.list_series(folder)["series"] if os.path.isdir(folder) else []
        except (InputError, OSError):
            found = []
        _series_cache.clear()
        _series_cache[folder] = [("AUTO", "Automatic", "The CT and PET series with the most slices")] + [
            (s["id"], f"{s['modality']} {('#' + s['number']) if s['number'] else ''} - {s['slices']} slices",
             f"{s['size'][0]}x{s['size'][1]}, id {s['id']}") for s in found]
    return _series_cache[folder]


class PETCT_OT_import_study(bpy.types.Operator):
    """Import a CT (and optional PET and MR) study as one fused Volume object.
    Each may be a DICOM folder or file, a NIfTI, NRRD or TIFF file. Esc cancels"""
    bl_idname = "petct.import_study"
    bl_label = "Import PET/CT Study"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH", name="CT Folder", options={"SKIP_SAVE"})
    filepath: StringProperty(subtype="FILE_PATH", name="CT File", options={"SKIP_SAVE"},
                             description="A NIfTI/NRRD/TIFF/DICOM file instead of a folder")
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    pet_directory: StringProperty(subtype="FILE_PATH", name="PET Folder or File",
                                  description="Empty: the PET series in the CT folder, if there is one")
    mr_directory: StringProperty(subtype="FILE_PATH", name="MR Folder or File",
                                 description="An MR in the CT's frame of reference, fused as a third image. "
                                             "Empty: the MR series in the CT folder, if one is chosen below")
    ct_series: EnumProperty(name="CT Series", items=_series_items)
    pet_series: EnumProperty(name="PET Series", items=_series_items)
    mr_series: EnumProperty(name="MR Series", items=_series_items)

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "ct_series")
        for key in ("pet", "mr"):
            layout.prop(self, f"{key}_directory")
            layout.prop(self, f"{key}_series")

    def invoke(self, context, event):
        if self._ct_path():          # a file dropped on the viewport (the FileHandler)
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def _ct_path(self) -> str:
        """The CT source: the chosen or dropped file (a DICOM file means its folder), else
        the chosen folder."""
        path = bpy.path.abspath(self.filepath) if self.filepath else ""
        if not path and self.directory and len(self.files) == 1 and self.files[0].name:
            path = os.path.join(bpy.path.abspath(self.directory), self.files[0].name)
        if path and os.path.isfile(path):
            return os.path.dirname(path) if path.lower().endswith(DICOM_SUFFIXES) else path
        return bpy.path.abspath(self.directory) if self.directory else ""

    def _steps(self):
        from ..addon import commands
        ct_id = None if self.ct_series in ("", "AUTO") else self.ct_series
        (pet_path, pet_id), (mr_path, mr_id) = self._source("pet"), self._source("mr")
        return commands.import_steps(self._ct_path(), pet_path, ct_id, pet_id, mr_path=mr_path, mr_series=mr_id)

    def _source(self, key: str):
        """(path, series id) of the PET or MR: its own folder or file, else the CT folder
        when a series of it there is chosen; (None, None) when there is none."""
        series = getattr(self, f"{key}_series")
        series_id = None if series in ("", "AUTO") else series
        folder = getattr(self, f"{key}_directory")
        path = bpy.path.abspath(folder) if folder else None
        if path is None and series_id is not None:
            path = self._ct_path()
        return path, series_id

    def _finish(self, context, grids, notes):
        from ..addon import commands, study
        obj = commands.add_study(context.scene, grids, study.new_vdb_path(bpy.data.filepath))
        for line in notes:
            self.report({"INFO"}, line)
        for other in context.view_layer.objects:
            other.select_set(False)
        context.view_layer.objects.active = obj
        obj.select_set(True)
        self.report({"INFO"}, f"imported {', '.join(g.modality for g in grids)} as {obj.name}")

    def execute(self, context):
        if not self._ct_path():
            self.report({"ERROR"}, "choose a CT folder or file")
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:  # scripts, background: read in one go
            try:
                from ..addon.core.dicom_read import drive
                grids, notes = drive(self._steps())
                self._finish(context, grids, notes)
            except (InputError, OSError) as e:
                self.report({"ERROR"}, str(e))
                return {"CANCELLED"}
            return {"FINISHED"}
        # Interactive: read a few slices per timer tick, so Esc can cancel a long series.
        wm = context.window_manager
        try:
            self._gen = self._steps()
        except (InputError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def _stop(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        self._gen.close()  # nothing was written: the scene and the files stay as they were

    def modal(self, context, event):
        if event.type == "ESC":
            self._stop(context)
            self.report({"WARNING"}, "import cancelled; nothing changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        deadline = time.perf_counter() + 0.05
        try:
            while time.perf_counter() < deadline:
                context.window_manager.progress_update(int(100 * next(self._gen)))
        except StopIteration as done:
            self._stop(context)
            grids, notes = done.value
            try:
                self._finish(context, grids, notes)
            except (InputError, OSError) as e:
                self.report({"ERROR"}, str(e))
                return {"CANCELLED"}
            return {"FINISHED"}
        except (InputError, OSError) as e:
            self._stop(context)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}


class PETCT_FH_import(bpy.types.FileHandler):
    """Drop a NIfTI, NRRD, TIFF or DICOM file on the 3D viewport to import it as a study
    (a DICOM file brings its folder's series)."""
    bl_idname = "PETCT_FH_import"
    bl_label = "PET/CT Study"
    bl_import_operator = "petct.import_study"
    bl_file_extensions = ".nii;.nii.gz;.nrrd;.nhdr;.dcm;.ima;.tif;.tiff"

    @classmethod
    def poll_drop(cls, context):
        return context.area is not None and context.area.type == "VIEW_3D"
