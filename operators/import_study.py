"""Import a study from the UI: File > Import > PET/CT Study, the panel's button, or a file
dropped on the viewport. The file browser lists the series of the folder in view; Automatic
takes the folder's CT, PET and MR (each the series with the most slices) and its segmentations.
Nothing is remembered from one import to the next (a PET of an earlier study must never be
fused with a new CT). The reading is commands.import_steps, the CLI's own path, run a few
slices per timer tick with progress in the status bar; Esc cancels. The study then goes into
the user's scene (commands.add_study), the viewports and a study camera frame it."""
import os
import time

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, StringProperty

from ..addon.host import caches
from ..addon.core.errors import InputError
from ..addon.core.modality import BY_KEY
from .common import report_from_modal
from ..addon.ui.panel import labels
from ..addon import commands
from ..addon.scene import render_settings, study
from ..addon.core import segments

DICOM_SUFFIXES = (".dcm", ".ima")
AUTO, NONE = "AUTO", "NONE"
_listing = caches.cache("import folder listing")   # the folder last listed -> loaders.list_series's record (or an error line)
# Where each study of this session was imported from (object name -> folder): Add Segmentation
# opens its file browser there. Never saved: a folder's path can hold a patient's name.
source_folders: dict = {}


def browsed_folder(op, context) -> str:
    """The folder the file browser shows now (the operator's own `directory` is only set when
    it runs), else the operator's."""
    params = getattr(getattr(context, "space_data", None), "params", None)
    folder = getattr(params, "directory", b"") if params is not None else b""
    if isinstance(folder, bytes):
        folder = folder.decode("utf-8", "surrogateescape")
    return bpy.path.abspath(folder or op.directory or "")


def folder_listing(folder: str) -> dict:
    """What the folder holds (series, segmentations), searched once within the file browser's
    limits (limits.BROWSE_WALK): {"series": [...], "segmentations": [...], "summary": ...}."""
    if folder not in _listing:
        from ..addon.core import limits, loaders
        try:
            found = loaders.list_series(folder, limits.BROWSE_WALK) if os.path.isdir(folder) else {}
        except (InputError, OSError) as e:
            found = {"error": str(e)}
        _listing.clear()
        _listing[folder] = found
    return _listing[folder]


def series_label(s: dict) -> str:
    """A series in a menu: modality, series number, slices and size; no patient data."""
    number = f" #{s['number']}" if s["number"] else ""
    modality = BY_KEY[s["modality"]].label if s["modality"] in BY_KEY else s["modality"].upper()
    return f"{modality}{number}, {s['slices']} slices, {s['size'][0]}x{s['size'][1]}"


def _series_items(key: str):
    def items(self, context):
        listing = folder_listing(browsed_folder(self, context))
        found = [s for s in listing.get("series", []) if s["modality"] == key]
        auto = (AUTO, "Automatic", f"The {BY_KEY[key].label} series with the most slices in the folder"
                + ("" if found else f" (none found: no {BY_KEY[key].label})"))
        options = [auto] + ([] if key == "ct" else [(NONE, "None", f"No {BY_KEY[key].label}")])
        # Blender keeps the strings of dynamic items only while something holds them.
        _items_kept[key] = options + [(s["id"], series_label(s), f"{series_label(s)}, id {s['id']}")
                                      for s in found]
        return _items_kept[key]
    return items


_items_kept: dict = {}


class PETCT_OT_import_study(bpy.types.Operator):
    """Import a PET/CT study as one fused Volume object: a DICOM folder (its CT, PET and MR
    and its segmentations) or a NIfTI, NRRD or TIFF file. Esc cancels"""
    bl_idname = "petct.import_study"
    bl_label = "Import PET/CT Study"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH", name="Folder", options={"SKIP_SAVE"})
    filepath: StringProperty(subtype="FILE_PATH", name="File", options={"SKIP_SAVE"},
                             description="A NIfTI/NRRD/TIFF/DICOM file instead of a folder")
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    filter_glob: StringProperty(default="*.dcm;*.ima;*.nii;*.nii.gz;*.nrrd;*.nhdr;*.tif;*.tiff;*",
                                options={"HIDDEN", "SKIP_SAVE"})
    ct_series: EnumProperty(name="CT", items=_series_items("ct"), options={"SKIP_SAVE"},
                            description="The CT series of the folder")
    pet_series: EnumProperty(name="PET", items=_series_items("pet"), options={"SKIP_SAVE"},
                             description="The PET series of the folder, or none")
    mr_series: EnumProperty(name="MR", items=_series_items("mr"), options={"SKIP_SAVE"},
                            description="An MR series of the folder in the CT's frame of reference, or none")
    pet_directory: StringProperty(subtype="FILE_PATH", name="PET", options={"SKIP_SAVE"},
                                  description="A PET from another folder or file (instead of the folder's)")
    mr_directory: StringProperty(subtype="FILE_PATH", name="MR", options={"SKIP_SAVE"},
                                 description="An MR from another folder or file, in the CT's frame of reference")
    use_segmentations: BoolProperty(name="Segmentations", default=True, options={"SKIP_SAVE"},
                                    description="Add the folder's RTSTRUCT and SEG objects drawn on the "
                                                "series imported, as segments")
    fuse_anyway: BoolProperty(name="Fuse Anyway", default=False, options={"SKIP_SAVE"},
                              description="Fuse a PET or MR whose frame of reference or patient differs from "
                                          "the CT's, as their headers place them; the study then shows a "
                                          "warning for as long as it exists")

    def draw(self, context):
        layout = self.layout
        folder = browsed_folder(self, context)
        listing = folder_listing(folder)
        col = layout.column(align=True)
        col.use_property_split = True
        col.use_property_decorate = False
        for key in ("ct", "pet", "mr"):
            col.prop(self, f"{key}_series")
        col.separator()
        col.prop(self, "pet_directory", text="PET File")
        col.prop(self, "mr_directory", text="MR File")
        segs = listing.get("segmentations", [])
        row = layout.row()
        row.enabled = bool(segs)
        row.prop(self, "use_segmentations", text=f"Segmentations ({len(segs)})")
        layout.prop(self, "fuse_anyway")
        labels(layout.box(), context, listing.get("error") or listing.get("summary") or "")

    def invoke(self, context, event):
        if self._ct_path():          # a file dropped on the viewport (the FileHandler)
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def _ct_path(self) -> str:
        """The chosen or dropped file (a DICOM file means its folder), else the folder."""
        path = bpy.path.abspath(self.filepath) if self.filepath else ""
        if not path and self.directory and len(self.files) == 1 and self.files[0].name:
            path = os.path.join(bpy.path.abspath(self.directory), self.files[0].name)
        if path and os.path.isfile(path):
            return os.path.dirname(path) if path.lower().endswith(DICOM_SUFFIXES) else path
        return bpy.path.abspath(self.directory) if self.directory else ""

    def _sources(self):
        """{key: Source} and the segmentation files: a folder's own series (Automatic, or the
        ones chosen), a PET or MR from its own field, or none."""
        path = self._ct_path()
        sources, segs, notes = {"ct": commands.Source(path)}, [], []
        if os.path.isdir(path):
            sources, segs, notes = commands.folder_sources(path)
        for key in ("ct", "pet", "mr"):
            chosen = getattr(self, f"{key}_series")
            other = getattr(self, f"{key}_directory", "") if key != "ct" else ""
            if other:
                sources[key] = commands.Source(bpy.path.abspath(other))
            elif chosen == NONE:
                sources.pop(key, None)
            elif chosen not in ("", AUTO) and os.path.isdir(path):
                sources[key] = commands.Source(path, chosen, scan=sources["ct"].scan)
        return sources, (segs if self.use_segmentations else []), notes

    def _steps(self):
        sources, self._seg_paths, self._notes = self._sources()
        return commands.import_steps(sources, fuse_anyway=self.fuse_anyway)

    def _finish(self, context, grids, notes, warnings):
        segs = []
        for path in self._seg_paths:
            found, more = segments.load_segmentation(path, grids[0])
            segs += found
            notes = notes + more
        obj = commands.add_study(context.scene, grids, study.new_vdb_path(bpy.data.filepath), segs, warnings)
        path = self._ct_path()
        source_folders[obj.name] = path if os.path.isdir(path) else os.path.dirname(path)
        for line in [*self._notes, *notes]:
            self.report({"INFO"}, line)
        for other in context.view_layer.objects:
            other.select_set(False)
        context.view_layer.objects.active = obj
        obj.select_set(True)
        frame_viewports(context)
        parts = ", ".join(g.modality for g in grids) + (f" and {len(segs)} segment(s)" if segs else "")
        for line in warnings:   # seen in the status bar, also when this runs in a modal step
            report_from_modal("WARNING", line)
        self.report({"INFO"}, f"imported {parts} as {obj.name}")
        render_settings.warn_if_cycles_renders_no_volumes(context.scene)

    def execute(self, context):
        if not self._ct_path():
            self.report({"ERROR"}, "choose a study's folder or a NIfTI, NRRD or TIFF file")
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:  # scripts, background: read in one go
            try:
                from ..addon.core.dicom_read import drive
                grids, notes, warnings = drive(self._steps())
                self._finish(context, grids, notes, warnings)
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
            report_from_modal("WARNING", "import cancelled; nothing changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        deadline = time.perf_counter() + 0.05
        try:
            while time.perf_counter() < deadline:
                context.window_manager.progress_update(int(100 * next(self._gen)))
        except StopIteration as done:
            self._stop(context)
            try:
                self._finish(context, *done.value)
            except (InputError, OSError) as e:
                report_from_modal("ERROR", str(e))
                return {"CANCELLED"}
            return {"FINISHED"}
        except (InputError, OSError) as e:
            self._stop(context)
            report_from_modal("ERROR", str(e))
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}


def frame_viewports(context):
    """Every 3D viewport of the window turned to the selected study (View Selected)."""
    window = context.window
    if window is None:
        return
    for area in window.screen.areas:
        if area.type != "VIEW_3D":
            continue
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        if region is not None:
            with context.temp_override(window=window, area=area, region=region):
                bpy.ops.view3d.view_selected()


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
