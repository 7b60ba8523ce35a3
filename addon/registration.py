"""Register and unregister every class, property, handler and CLI command; leave nothing behind."""
import os
import sys

import bpy
from bpy.app.handlers import persistent

from .host import caches, reports
from .render import preview
from .ui import properties
from .scene import render_settings
from ..operators import OPERATOR_CLASSES
from .ui.clip_gizmo import GIZMO_CLASSES
from .ui.histogram import HISTOGRAM_CLASSES
from .ui.panel import PANEL_CLASSES
from .ui.presets import PRESET_CLASSES
from ..nodes.material import build_study_material, material_is_intact
from .scene.segmentation import sync_surface_cuts
from .scene.study import migrate_id_properties, note_session_vdbs, sync_viewport_display
from .scene.study import relocate_vdbs
from .scene.study import prune_vdb_versions
from .core.errors import InputError
from .core.transfer import check_params

CLASSES = (*properties.CLASSES, *reports.CLASSES, *OPERATOR_CLASSES, *PRESET_CLASSES, *HISTOGRAM_CLASSES,
           *PANEL_CLASSES, *GIZMO_CLASSES)
_ENGINE_OWNER = object()   # the message-bus subscription to the scene's render engine
_cli_handle = None


_registered = False


def is_registered() -> bool:
    return _registered


def register(cli_command=None):
    """Every class, property and handler; `cli_command` (the package's entry point gives
    cli.blender_cli_command, so that this module needs nothing above it) becomes
    `blender -c petct` where this Blender has command-line commands."""
    global _cli_handle, _registered
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_props()
    preview.register()
    render_settings.register()
    reports.register()
    _subscribe_engine()
    if _on_load not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_on_load)
    if _on_save not in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.append(_on_save)
    if _after_save not in bpy.app.handlers.save_post:
        bpy.app.handlers.save_post.append(_after_save)
    bpy.types.TOPBAR_MT_file_import.append(_import_menu_entry)
    register_cli = getattr(bpy.utils, "register_cli_command", None)
    if register_cli is not None and cli_command is not None and _cli_handle is None:
        _cli_handle = register_cli("petct", cli_command)
    _registered = True
    _unregister_at_exit_in_module_mode()


def _unregister_at_exit_in_module_mode():
    """With bpy as a Python module, Blender 4.5 crashes at exit if property groups are
    still registered; the application unregisters add-ons itself."""
    import atexit
    if getattr(bpy.app, "module", False):
        atexit.unregister(_unregister_if_registered)
        atexit.register(_unregister_if_registered)


def _unregister_if_registered():
    if _registered:
        unregister()


def unregister():
    global _cli_handle, _registered
    _registered = False
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    bpy.types.TOPBAR_MT_file_import.remove(_import_menu_entry)
    if _on_load in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_on_load)
    if _on_save in bpy.app.handlers.save_pre:
        bpy.app.handlers.save_pre.remove(_on_save)
    if _after_save in bpy.app.handlers.save_post:
        bpy.app.handlers.save_post.remove(_after_save)
    bpy.msgbus.clear_by_owner(_ENGINE_OWNER)
    reports.unregister()
    render_settings.unregister()
    preview.unregister()
    caches.clear_all()
    properties.unregister_props()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)


def _import_menu_entry(self, context):
    """File > Import > PET/CT Study, beside Blender's other importers."""
    self.layout.operator("petct.import_study", text="PET/CT Study (DICOM, NIfTI, NRRD, TIFF)")


@persistent
def _on_load(_filepath=None):
    """Files across Blender lines: a study saved by another Blender may open without parts
    of its material or drivers; rebuild them from the study's own properties (the single
    source of truth) and say so once. Then make the viewport show the preview."""
    caches.clear_file_data()   # derived data of the file before: nothing of it may show in this one
    note_session_vdbs()
    for obj in bpy.data.objects:
        if obj.type != "VOLUME" or not obj.petct.is_study:
            continue
        migrate_id_properties(obj)
        if not material_is_intact(obj):
            build_study_material(obj)
            print(f"PET/CT Fusion: rebuilt the material of {obj.name!r} from its settings "
                  f"(the file was saved by Blender {'.'.join(map(str, bpy.data.version))})",
                  file=sys.stderr)
        sync_viewport_display(obj)
        sync_surface_cuts(obj)
        if not bpy.app.background:   # a .blend's contents are input too (a command refuses it itself)
            try:
                check_params(obj.petct.to_params(), f"the study {obj.name!r}")
            except InputError as e:
                reports.post("ERROR", str(e))
    _subscribe_engine()
    scene = bpy.context.scene
    if scene is not None:
        render_settings.sync(scene)   # F12 renders what the extension renders (other scenes: when they change)
        render_settings.warn_if_cycles_renders_no_volumes(scene)


def _subscribe_engine():
    """Switching the render engine to Cycles probes whether it renders volumes (the panel then
    says so); subscriptions end with a file load, so each load subscribes again."""
    bpy.msgbus.clear_by_owner(_ENGINE_OWNER)
    bpy.msgbus.subscribe_rna(key=(bpy.types.RenderSettings, "engine"), owner=_ENGINE_OWNER, args=(),
                             notify=_engine_changed)


def _engine_changed():
    scene = bpy.context.scene
    if scene is not None and not bpy.app.background:
        render_settings.warn_if_cycles_renders_no_volumes(scene)


@persistent
def _on_save(filepath=None, *_args):
    """A study imported into an unsaved file keeps its VDB when the file is saved."""
    relocate_vdbs(filepath if isinstance(filepath, str) and filepath else bpy.data.filepath)


@persistent
def _after_save(filepath=None, *_args):
    """Older versions of a study's VDB that the saved file no longer reads are removed."""
    path = filepath if isinstance(filepath, str) and filepath else bpy.data.filepath
    if path and not os.path.basename(path).startswith("."):   # not save_blend's temporary name
        prune_vdb_versions(path)
