import os
import time

import bpy
from bpy.props import EnumProperty, StringProperty

from ..addon.core.errors import InputError

_series_cache: dict[str, list] = {}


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
            (s["id"], f"{s['modality']} {s['description'] or '(no description)'} - {s['slices']} slices",
             f"{s['size'][0]}x{s['size'][1]}, id {s['id']}") for s in found]
    return _series_cache[folder]


class PETCT_OT_import_study(bpy.types.Operator):
    """Import a CT (and optional PET) study as one fused Volume object.
    CT and PET may each be a DICOM folder or file, a NIfTI, NRRD or TIFF file. Esc cancels"""
    bl_idname = "petct.import_study"
    bl_label = "Import PET/CT Study"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH", name="CT Folder")
    filepath: StringProperty(subtype="FILE_PATH", name="CT File",
                             description="A NIfTI/NRRD/TIFF/DICOM file instead of a folder")
    pet_directory: StringProperty(subtype="FILE_PATH", name="PET Folder or File",
                                  description="Empty: the PET series in the CT folder, if there is one")
    ct_series: EnumProperty(name="CT Series", items=_series_items)
    pet_series: EnumProperty(name="PET Series", items=_series_items)

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "ct_series")
        layout.prop(self, "pet_directory")
        layout.prop(self, "pet_series")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def _ct_path(self):
        if self.filepath and os.path.isfile(bpy.path.abspath(self.filepath)):
            return bpy.path.abspath(self.filepath)
        return bpy.path.abspath(self.directory)

    def _steps(self):
        """Generator over the whole read: yields fractions, returns (grids, notes)."""
        from ..addon.core import loaders
        ct_id = None if self.ct_series in ("", "AUTO") else self.ct_series
        pet_id = None if self.pet_series in ("", "AUTO") else self.pet_series
        pet_path = bpy.path.abspath(self.pet_directory) if self.pet_directory else None
        if pet_path is None and pet_id is not None:
            pet_path = self._ct_path()
        ct_steps = loaders.load_volume_steps(self._ct_path(), "ct", ct_id)
        ct, notes = yield from _scaled(ct_steps, 0.0, 0.5 if pet_path else 0.9)
        grids = [ct]
        if pet_path:
            pet, more = yield from _scaled(loaders.load_volume_steps(pet_path, "pet", pet_id), 0.5, 0.4)
            grids.append(pet)
            notes += more
        return grids, notes

    def _finish(self, context, grids, notes):
        from ..addon import study
        blend_dir = bpy.path.abspath("//") or bpy.app.tempdir
        obj = study.create_study_object(grids, os.path.join(blend_dir, "petct_study.vdb"))
        for line in notes:
            self.report({"INFO"}, line)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"imported {', '.join(g.modality for g in grids)} as {obj.name}")

    def execute(self, context):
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
        self._gen = self._steps()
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


def _scaled(steps, offset, scale):
    """A sub-generator's fractions mapped to [offset, offset + scale]; returns its value."""
    while True:
        try:
            fraction = next(steps)
        except StopIteration as done:
            return done.value
        yield offset + scale * fraction
