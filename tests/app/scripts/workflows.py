"""Blender's own workflows around a study, driven as a new user would in Debian's Blender
(its Cycles renders no volume grids): the default startup scene, File > Import through the
menus and the file browser (the series of the folder in view, a whole folder's CT, PET, MR
and segmentations), the viewport and a camera framing the study, F12 with EEVEE (saved for the
test to compare with `render --engine eevee`), the scene switched to Cycles (the panel's first
line and its Use EEVEE button, F12's error in the status bar and the Info log), errors an
import meets shown where the user looks, nothing remembered from one import to the next, and
the panel's Render Animation leaving every render setting as it was.

Arguments: the IBSI DICOM folder (CT, PET, MR and three RTSTRUCTs), a PNG picture, an empty
folder."""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402

import driver as d  # noqa: E402

ARGS = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
STUDY_DIR, PICTURE, EMPTY_DIR = (ARGS + ["", "", ""])[:3]
F12_SIZE = (96, 72)
S = {"renders": []}

MESSAGE_NO_VOLUMES = "Cycles in this Blender build renders no volume grids"


@bpy.app.handlers.persistent
def _render_done(scene, *_):
    S["renders"].append("complete")


@bpy.app.handlers.persistent
def _render_cancelled(scene, *_):
    S["renders"].append("cancelled")


class TEST_OT_which_button(bpy.types.Operator):
    """Copy the data path or Python command of the button under the mouse (ui.py's test key)."""
    bl_idname = "test.which_button"
    bl_label = "Which Button"

    def invoke(self, context, event):
        for op in (bpy.ops.ui.copy_data_path_button, bpy.ops.ui.copy_python_command_button):
            try:
                if op.poll() and op() == {"FINISHED"} and context.window_manager.clipboard:
                    break
            except RuntimeError:
                continue
        return {"FINISHED"}


def named(fn, name):
    fn.__name__ = name
    return fn


def until(predicate, name, timeout=60.0):
    polls = [0]

    def wait():
        polls[0] += 1
        if not predicate() and polls[0] * 0.2 < timeout:
            return d.Again(0.2)
        d.RESULT.setdefault("waits", {})[name] = round(polls[0] * 0.2, 1) if predicate() else "timeout"
        return 0.3
    return named(wait, f"until_{name}")


def studies():
    return [o for o in bpy.data.objects if o.type == "VOLUME" and o.petct.is_study]


def file_browser():
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "FILE_BROWSER":
                return win, area
    return None, None


def import_module():
    return d.extension_module("operators.import_study")


# ---------------------------------------------------------------- the default scene

def setup():
    bpy.utils.register_class(TEST_OT_which_button)
    km = bpy.context.window_manager.keyconfigs.addon.keymaps.new(name="User Interface")
    km.keymap_items.new("test.which_button", "X", "PRESS", ctrl=True, shift=True, alt=True)
    bpy.context.preferences.view.filebrowser_display_type = "SCREEN"
    bpy.app.handlers.render_complete.append(_render_done)
    bpy.app.handlers.render_cancel.append(_render_cancelled)
    scene = bpy.context.scene
    d.RESULT["startup"] = {"objects": sorted(o.name for o in scene.objects), "file": bpy.data.filepath,
                           "engine": scene.render.engine, "camera": scene.camera.name if scene.camera else None}
    return 0.5


# ---------------------------------------------------------------- File > Import

def away_from_popups():
    """An error popup closes when the mouse leaves it: away first, so the next click is the
    File menu's, not the popup's."""
    win, _area, region, _space = d.view3d()
    d.xdotool("mousemove", *d.to_screen(region, win, region.width // 2, region.height // 3))
    return 1.0


def click():
    d.xdotool("click", "1")
    return 0.8


def _menu_open_at(x: int, y: int) -> bool:
    """Whether a menu's dark box covers screen point (x, y) (the viewport is lighter)."""
    image = d.read_screen(d.window_shot("menu_check"))
    return bool(image[y - 3:y + 3, x - 3:x + 3].mean() < 0.13)


def open_file_import_menu():
    """File > Import as a user opens it: move to File, click, move to Import, click; if the
    submenu is not open then (a click that only gave the window the focus back after a file
    browser closed), Escape and again, three times at most."""
    state = S.setdefault("menu", {"step": 0, "tries": 0})
    step = state["step"]
    state["step"] += 1
    if step == 0:
        d.xdotool("mousemove", 40, 13)
        return d.Again(0.3)
    if step in (1, 3):
        d.xdotool("click", "1")
        return d.Again(0.8 if step == 1 else 1.0)
    if step == 2:
        d.xdotool("mousemove", 90, 311)        # File > Import at the default window size
        return d.Again(0.4)
    if _menu_open_at(400, 320):
        d.RESULT["menu_tries"] = state["tries"] + 1
        return 0.2
    state["tries"] += 1
    if state["tries"] >= 3:
        raise RuntimeError("File > Import did not open")
    d.xdotool("key", "Escape", "Escape")
    state["step"] = 0
    return d.Again(0.5)


def find_last_import_entry():
    """The Import submenu's last row (ours: appended to Blender's importers), found in a
    screenshot: the menu is the dark box right of the File menu; its last row lies just
    above its lower edge. Key presses do not reach a button under the mouse while a menu is
    open, so the rows cannot be asked which operator they run."""
    image = d.read_screen(d.window_shot("file_import_menu"))
    column = image[300:800, 400].mean(axis=1)
    dark = column < 0.13
    top = int(dark.argmax())
    bottom = top + int((~dark[top:]).argmax())      # the first row below the menu that is not dark
    S["entry"] = (400, 300 + bottom - 12)
    d.RESULT["import_menu_entry"] = list(S["entry"])
    d.xdotool("mousemove", *S["entry"])
    return 0.5


def probe_buttons():
    again = S["map"].step()
    return again if again is not None else 0.3


def browse_to_study():
    win, area = file_browser()
    d.RESULT["file_browser_opened"] = area is not None and \
        area.spaces.active.active_operator.bl_idname == "PETCT_OT_import_study"
    area.spaces.active.params.directory = STUDY_DIR.encode()
    return 1.5


def browser_shown():
    """What the browser shows for the folder in view: its series in each menu."""
    d.window_shot("file_browser_study")
    kept = import_module()._items_kept
    d.RESULT["series_menus"] = {key: [label for _id, label, _tip in items] for key, items in kept.items()}
    d.RESULT["browser_listing"] = next(iter(import_module()._listing.values()), {})
    S["before_import"] = len(studies())
    d.xdotool("key", "Return")
    return 0.5


def imported():
    obj = studies()[-1]
    scene = bpy.context.scene
    rv3d = d.view3d()[3].region_3d
    centre = [sum(c[i] for c in obj.bound_box) / 8 for i in range(3)]
    world_centre = obj.matrix_world @ __import__("mathutils").Vector(centre)
    d.RESULT["imported"] = {
        "grids": sorted(g.name for g in obj.data.grids if not g.name.startswith("seg_")),
        "segments": [s.name for s in obj.petct.segments], "camera": scene.camera.name,
        "startup_objects_kept": all(n in scene.objects for n in d.RESULT["startup"]["objects"]),
        "view_to_study_m": (rv3d.view_location - world_centre).length,
        "view_distance_m": rv3d.view_distance,
        "pet_directory_remembered": bpy.context.window_manager.operator_properties_last(
            "petct.import_study").pet_directory}
    d.screenshot("after_import", redraws=2)
    return 0.5


# ---------------------------------------------------------------- F12 with EEVEE

def f12_eevee():
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = F12_SIZE
    scene.render.resolution_percentage = 100
    scene.eevee.taa_render_samples = 8                  # the user's choice; F12 keeps it
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    S["renders"].clear()
    win, _area, region, _space = d.view3d()
    d.xdotool("mousemove", *d.to_screen(region, win, 300, 300))
    d.RESULT["eevee_settings_at_f12"] = {k: getattr(scene.eevee, k) for k in (
        "volumetric_tile_size", "volumetric_samples", "volumetric_start", "volumetric_end",
        "use_volume_custom_range")}
    return 0.4


def press_f12():
    d.press("F12")
    return 2.0


def save_render():
    d.window_shot("f12_eevee")
    out = os.path.join(d.OUT, "f12_eevee.exr")
    bpy.data.images["Render Result"].save_render(out, scene=bpy.context.scene)
    d.RESULT["f12_eevee"] = d.save_array("f12_eevee", d.read_screen(out))    # linear RGB, row 0 on top
    d.close_render_window()
    blend = os.path.join(d.OUT, "saved", "study.blend")
    os.makedirs(os.path.dirname(blend), exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    d.RESULT["saved_blend"] = blend
    return 1.0


# ---------------------------------------------------------------- Render Reference, Add Segmentation

def reference_start():
    S["reference_png"] = os.path.join(os.path.dirname(bpy.data.filepath), "study_reference.png")
    if os.path.exists(S["reference_png"]):
        os.remove(S["reference_png"])
    with d.override():
        S["reference_result"] = sorted(bpy.ops.petct.render_reference("INVOKE_DEFAULT"))
    S["reference_modal"] = "PETCT_OT_render_reference" in d.modal_operators()
    return 0.3


def reference_done():
    shown = [a.spaces.active.image.name for w in bpy.context.window_manager.windows for a in w.screen.areas
             if a.type == "IMAGE_EDITOR" and a.spaces.active.image is not None]
    d.window_shot("reference_shown")
    d.RESULT["reference"] = {"result": S["reference_result"], "modal": S["reference_modal"],
                             "png": os.path.isfile(S["reference_png"]), "shown": shown}
    d.close_render_window()
    if os.path.isfile(S["reference_png"]):
        os.remove(S["reference_png"])
    return 0.5


def reference_cancel():
    S["log_before"] = len(d.report_log())
    with d.override():
        bpy.ops.petct.render_reference("INVOKE_DEFAULT")
    win, _area, region, _space = d.view3d()
    d.xdotool("mousemove", *d.to_screen(region, win, 300, 300))
    return 0.3


def press_escape():
    d.xdotool("key", "Escape")
    return 0.5


def reference_cancelled():
    d.RESULT["reference_cancelled"] = {"png": os.path.isfile(S["reference_png"]),
                                       "reports": d.report_log()[S["log_before"]:]}
    return 0.3


def add_segmentation_browser():
    with d.override():
        bpy.ops.petct.add_segmentation("INVOKE_DEFAULT")
    return 1.0


def segmentation_browser_folder():
    win, area = file_browser()
    folder = area.spaces.active.params.directory if area else b""
    d.RESULT["segmentation_browser"] = (folder.decode() if isinstance(folder, bytes) else folder)
    d.RESULT["windows_with_browser"] = [[a.type for a in w.screen.areas] for w in bpy.context.window_manager.windows]
    if area is not None:   # Escape reaches the window under the mouse (no window manager here)
        d.xdotool("mousemove", win.x + win.width // 2, 1000 - (win.y + win.height // 2))
    return 0.3


def close_browser():
    d.xdotool("key", "Escape")
    return 0.5


def browser_closed():
    """The browser gone after Escape; if the key went elsewhere, closed by its Cancel."""
    win, area = file_browser()
    d.RESULT["browser_closed_by_escape"] = area is None
    if area is not None:
        region = next(r for r in area.regions if r.type == "WINDOW")
        with bpy.context.temp_override(window=win, area=area, region=region):
            bpy.ops.file.cancel()
    return 0.5


# ---------------------------------------------------------------- Cycles on this build

def switch_to_cycles():
    bpy.context.scene.render.engine = "CYCLES"
    bpy.context.scene.cycles.samples = 1            # what it renders is black anyway: no need to wait
    _win, _area, _region, space = d.view3d()
    space.show_region_ui = True
    return 1.0


def petct_tab():
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    ui.active_panel_category = "PET/CT"
    return 3.0          # the probe runs on a timer, then the panel redraws


def map_sidebar():
    d.screenshot("sidebar_cycles", redraws=2)
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    S["map"] = d.ButtonMap([d.to_screen(ui, win, x, y) for y in range(ui.height - 6, ui.height - 200, -8)
                            for x in (int(ui.width * 0.3), int(ui.width * 0.6))], key="ctrl+shift+alt+x")
    return 0.2


def cycles_f12():
    engines = d.extension_module("addon.host.engines")
    d.RESULT["cycles_probe"] = engines.known_to_render_volumes("cycles")
    d.RESULT["sidebar_buttons"] = sorted(S["map"].found)
    S["renders"].clear()
    S["log_before_f12"] = len(d.report_log())
    win, _area, region, _space = d.view3d()
    d.xdotool("mousemove", *d.to_screen(region, win, 300, 300))
    return 0.4


def cycles_f12_shown():
    d.status_bar_shot("cycles_f12_status")      # while the render runs: the report is fresh
    return 0.2


def after_cycles_f12():
    d.close_render_window()
    log = d.report_log()
    d.RESULT["cycles_f12_reports"] = log[S["log_before_f12"]:]
    return 0.5


def use_eevee_button():
    point = S["map"].where("bpy.ops.petct.use_eevee()")
    d.xdotool("mousemove", *point)
    return 0.4


def after_use_eevee():
    """Clicked until the engine changes (the first click after a window closed may only
    activate the main window again), three times at most."""
    S["eevee_clicks"] = S.get("eevee_clicks", 0) + 1
    engine = bpy.context.scene.render.engine
    if engine == "CYCLES" and S["eevee_clicks"] < 3:
        return d.Insert([use_eevee_button, click, after_use_eevee])
    d.RESULT["engine_after_button"] = engine
    d.RESULT["use_eevee_clicks"] = S["eevee_clicks"]
    return 0.3


# ---------------------------------------------------------------- errors where a user sees them

def browser_import(name: str, folder: str, filename: str = ""):
    """The import's file browser at `folder` (and `filename` picked), Return: what a user
    does; the error must reach the status bar and the Info log as Blender's own do."""
    def start():
        S["log_before"] = len(d.report_log())
        with d.override():
            bpy.ops.petct.import_study("INVOKE_DEFAULT")
        return 1.0

    def browse():
        _win, area = file_browser()
        area.spaces.active.params.directory = folder.encode()
        area.spaces.active.params.filename = filename
        return 1.0

    def enter():
        d.xdotool("key", "Return")
        return 1.5

    def early():
        d.status_bar_shot(f"{name}_error_early")
        return 2.0

    def shown():
        d.status_bar_shot(f"{name}_error")
        d.RESULT.setdefault("import_errors", {})[name] = d.report_log()[S["log_before"]:]
        return 0.5
    return [named(start, f"{name}_start"), until(lambda: file_browser()[1] is not None, f"{name}_browser", 10),
            named(browse, f"{name}_browse"), named(enter, f"{name}_enter"),
            named(early, f"{name}_early"), named(shown, f"{name}_shown")]


# ---------------------------------------------------------------- Render Animation

def render_animation():
    """The panel's Render Animation, as its dialog's OK runs it: a modal job, one frame a step."""
    render_settings = d.extension_module("addon.scene.render_settings")
    scene = bpy.context.scene
    S["before"] = render_settings.snapshot(scene)
    S["folder"] = os.path.join(d.OUT, "animation")
    with d.override():
        S["animation_result"] = sorted(bpy.ops.petct.animate(kind="turntable", frames=2, engine="eevee",
                                                             use_scene_size=False, width=32, height=32,
                                                             directory=S["folder"]))
    S["modal_seen"] = "PETCT_OT_animate" in d.modal_operators()
    return 0.5


def animation_done():
    render_settings = d.extension_module("addon.scene.render_settings")
    after = render_settings.snapshot(bpy.context.scene)
    before = S["before"]
    changed = {f"{struct}.{k}": [str(before[struct][k]), str(after[struct].get(k))]
               for struct in before for k in before[struct] if before[struct][k] != after[struct].get(k)}
    d.RESULT["animation"] = {"result": S["animation_result"], "modal": S["modal_seen"], "changed": changed,
                             "frames": sorted(f for f in os.listdir(S["folder"]) if f.endswith(".png")),
                             "mp4": os.path.isfile(os.path.join(S["folder"], "turntable.mp4"))}
    return 0.5


STEPS = [
    setup,
    # errors an import meets, before any other report's banner holds the status bar (Blender
    # then keeps showing that one: measured, the error is in the popup and the Info log only)
    *browser_import("picture", os.path.dirname(PICTURE), os.path.basename(PICTURE)),
    *browser_import("empty", EMPTY_DIR),
    # File > Import > PET/CT Study, by the menus
    away_from_popups, open_file_import_menu, find_last_import_entry, click,
    until(lambda: file_browser()[1] is not None, "file_browser", 10), browse_to_study, browser_shown,
    until(lambda: len(studies()) > S["before_import"] and not d.modal_operators(), "imported", 120), imported,
    # F12 with EEVEE
    f12_eevee, press_f12, until(lambda: "complete" in S["renders"], "f12_eevee", 300), save_render,
    # Render Reference as a job with progress, shown in an Image Editor, beside the .blend; Esc
    reference_start, until(lambda: "PETCT_OT_render_reference" not in d.modal_operators(), "reference", 120),
    reference_done, reference_cancel, press_escape,
    until(lambda: "PETCT_OT_render_reference" not in d.modal_operators(), "reference_cancel", 30),
    reference_cancelled,
    # Add Segmentation's browser at the folder the study came from
    add_segmentation_browser, segmentation_browser_folder, close_browser,
    until(lambda: file_browser()[1] is None, "segmentation_browser_closed", 3), browser_closed,
    # the scene switched to Cycles
    switch_to_cycles, petct_tab, map_sidebar, probe_buttons, cycles_f12, press_f12, cycles_f12_shown,
    until(lambda: S["renders"], "f12_cycles", 120), after_cycles_f12,
    use_eevee_button, click, after_use_eevee,
    render_animation, until(lambda: "PETCT_OT_animate" not in d.modal_operators(), "animation", 300),
    animation_done,
]
d.run(STEPS)
