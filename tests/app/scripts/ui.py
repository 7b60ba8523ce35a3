"""The whole UI in the application, driven by real mouse and keyboard events (xdotool):
the sidebar tab and its sub-panels, controls edited by typing into their fields (the
viewport follows), a lookup table picked from its menu, undo, the preset menu (apply,
add, remove), the histogram image in the panel, the import operator's file browser with
its progress and Esc, classification and denoising with progress and Esc, and a file
dropped on the viewport (the FileHandler). Buttons are found as a user would point at
them: hover and ask Blender which button it is (driver.ButtonMap).

Blender takes events only between steps; a click counts only on a button the mouse has
already hovered in an earlier step, so every click is two steps (hover, then press)."""
import hashlib
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402

import driver as d  # noqa: E402

ARGS = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
CT_DIR, DROP_FILE, LARGE_CT_DIR = (ARGS + ["", "", ""])[:3]   # the last: a series long enough to cancel
S = {}     # state between steps
PANELS = ("PETCT_PT_study", "PETCT_PT_ct", "PETCT_PT_pet", "PETCT_PT_fusion", "PETCT_PT_preview",
          "PETCT_PT_classification", "PETCT_PT_render")


class TEST_OT_which_button(bpy.types.Operator):
    """Copy the data path (a property) or the Python command (an operator) of the button
    under the mouse: Blender's own two copy operators, behind one test key."""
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


# ---------------------------------------------------------------- helpers

def _p():
    return d.study().petct


def _volumes():
    return sum(1 for o in bpy.data.objects if o.type == "VOLUME")


def vdb_hash():
    with open(bpy.path.abspath(d.study().data.filepath), "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def named(fn, name):
    fn.__name__ = name
    return fn


def until(predicate, name: str, timeout: float = 8.0):
    """A step that waits (polling from the event loop) until predicate() holds; records
    how long it took, or that it never did."""
    polls = [0]

    def wait():
        polls[0] += 1
        if not predicate() and polls[0] * 0.1 < timeout:
            return d.Again(0.1)
        d.RESULT.setdefault("waits", {})[name] = round(polls[0] * 0.1, 1) if predicate() else "timeout"
        return 0.2
    return named(wait, f"until_{name}")


def attempt(steps, check, name: str, tries: int = 3, timeout: float = 3.0):
    """The steps, then a wait for check(); if it does not hold, the steps again (up to
    `tries` times: a software-rendered UI sometimes drops an event); records the tries."""
    count = [0]
    polls = [0]

    def verify():
        polls[0] += 1
        if check():
            d.RESULT.setdefault("tries", {})[name] = count[0] + 1
            return 0.2
        if polls[0] * 0.1 < timeout:
            return d.Again(0.1)
        count[0] += 1
        polls[0] = 0
        if count[0] < tries:
            return d.Insert([pause(0.5), *steps, named(verify, f"verify_{name}")])
        d.RESULT.setdefault("tries", {})[name] = "failed"
        return 0.2
    return [*steps, named(verify, f"verify_{name}")]


def pause(seconds: float):
    return named(lambda: seconds, f"pause_{seconds}")


def click(point, name: str, after: float = 0.8, button: str = "1"):
    """Steps: hover over point() (a function, called when the step runs), then press."""
    def hover():
        S["at"] = point()
        d.xdotool("mousemove", *S["at"])
        return 0.4

    def press():
        d.xdotool("click", button)
        return after
    return [named(hover, f"{name}_hover"), named(press, f"{name}_press")]


def button(text: str):
    return lambda: S["map"].where(text)


def key(*keys, name: str, after: float = 0.5):
    def press():
        d.xdotool("key", *keys)
        return after
    return named(press, name)


def over_viewport():
    win, _area, region, _space = d.view3d()
    return d.to_screen(region, win, 300, 300)


def shot(name: str, redraws: int = 2):
    return named(lambda: d.screenshot(name, redraws=redraws) and None, f"shot_{name}")


def hidden_shot(name: str):
    """The same view with the study hidden: what the viewport shows without it."""
    obj = d.study()
    obj.hide_set(True)
    try:
        d.screenshot(name, redraws=2)
    finally:
        obj.hide_set(False)


def record(name: str, value):
    return named(lambda: d.RESULT.__setitem__(name, value()), f"record_{name}")


# ---------------------------------------------------------------- setup and map

def setup():
    d.open_all_panels()
    bpy.utils.register_class(TEST_OT_which_button)
    km = bpy.context.window_manager.keyconfigs.addon.keymaps.new(name="User Interface")
    km.keymap_items.new("test.which_button", "X", "PRESS", ctrl=True, shift=True, alt=True)
    bpy.context.preferences.view.filebrowser_display_type = "SCREEN"   # in this window
    _win, _area, _region, space = d.view3d()
    space.show_region_ui = True
    d.frame_study()
    d.study().select_set(False)   # active (the panel shows it) but not outlined over the preview
    S["vdb_hash"] = vdb_hash()
    if os.path.isfile(preset_file()):      # left by an earlier run in this profile
        os.remove(preset_file())
    counts = d.RESULT.setdefault("panel_draws", {})
    for name in PANELS:   # count each panel's real draws: a function appended to the panel
        getattr(bpy.types, name).append(lambda self, context, _n=name: counts.__setitem__(_n, counts.get(_n, 0) + 1))
    return 0.8


def tabs():
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    d.RESULT["sidebar"] = d.region_rect(ui, win)
    d.screenshot("sidebar_item_tab", redraws=1)
    ui.active_panel_category = "PET/CT"
    d.RESULT["tab"] = ui.active_panel_category
    return 0.8


def map_sidebar(name: str, top_fraction: float = 1.0, right_end: bool = True):
    """Steps: hover over a grid of sidebar points (the top `top_fraction` of it), asking
    Blender which button each is; then let the modifiers go."""
    def start():
        d.screenshot(f"sidebar_{name}", redraws=1)
        win, _area, ui = d.region_of("VIEW_3D", "UI")
        xs = [int(ui.width * 0.2), int(ui.width * 0.45), int(ui.width * 0.75)]
        if right_end:
            xs += list(range(ui.width - 95, ui.width - 19, 10))   # icon buttons at a row's end
        S["map"] = d.ButtonMap([d.to_screen(ui, win, x, y)
                                for y in range(ui.height - 6, int(ui.height * (1 - top_fraction)) + 6, -10)
                                for x in xs], key="ctrl+shift+alt+x")

    def step():
        again = S["map"].step()
        if again is None:
            d.RESULT.setdefault("buttons", {}).update({k: v[:1] for k, v in S["map"].found.items()})
            return 0.3
        return again
    return [named(start, f"map_{name}"), named(step, f"map_{name}_probe")]


def edit_field(path: str, text: str, check, name: str):
    """Double-click a field (it becomes a text field), select its text, type, Enter, until
    the property holds the value."""
    def hover():
        d.xdotool("mousemove", *S["map"].where(path))
        return 0.4

    def press():
        d.xdotool("click", "--repeat", "2", "--delay", "70", "1")
        return 0.6

    def type_value():
        d.screenshot(f"{name}_editing", redraws=0)
        d.xdotool("key", "ctrl+a")
        d.xdotool("type", "--delay", "30", text)
        d.xdotool("key", "Return")
        return 0.3
    return attempt([named(hover, f"{name}_hover"), named(press, f"{name}_press"), named(type_value, f"{name}_type")],
                   check, name)


def clip_state():
    material = d.extension_module("nodes.material")
    study = d.study()
    return {"clip_min_x": round(study.petct.clip_min[0], 4),
            "clip_group": study.data.materials[0].node_tree.nodes.get("Clip") is not None,
            "intact": material.material_is_intact(study)}


# ---------------------------------------------------------------- the steps

# A cut typed into the panel (its field shows once the sidebar is scrolled) brings the
# material's Clip group in, left out while nothing is cut; the cut is then taken back.
CLIP = [record("clip_before", clip_state),
        *edit_field("petct.clip_min[0]", "0.5", lambda: abs(_p().clip_min[0] - 0.5) < 1e-6, "clip"),
        record("clip_after", clip_state), shot("after_clip_edit"),
        named(lambda: _p().clip_min.__setitem__(0, 0.0), "clip_reset")]

EDITS = [
    shot("before_edits"),
    *edit_field("petct.fusion_ratio", "0.2", lambda: abs(_p().fusion_ratio - 0.2) < 1e-6, "fusion"),
    shot("after_fusion_edit"),
    *edit_field("petct.ct.centre", "700", lambda: _p().ct.centre == 700.0, "centre"),
    shot("after_centre_edit"),
    # A lookup table from its menu: each item has an accelerator key (its underlined letter).
    *attempt([*click(button("petct.pet.lut"), "lut_menu", after=1.0), shot("lut_menu_open", redraws=0),
              key("g", name="lut_grayscale")], lambda: _p().pet.lut == "grayscale", "lut"),
    shot("after_lut_pick"),
    # Undo takes back the last edit, and only that.
    named(lambda: d.xdotool("mousemove", *over_viewport()) and None, "undo_hover"), pause(0.4),
    *attempt([key("ctrl+z", name="undo")], lambda: _p().pet.lut == "hot", "undo", tries=1),
    record("after_undo", lambda: {"lut": _p().pet.lut, "centre": _p().ct.centre,
                                  "fusion": round(_p().fusion_ratio, 4)}),
]


def preset_file():
    return os.path.join(bpy.utils.user_resource("SCRIPTS"), "presets", "petct_fusion", "ct", "ui_test.py")


def plus_offset(dx, dy):
    return lambda: (S["plus"][0] + dx, S["plus"][1] + dy)


def remember_plus():
    S["plus"] = S["map"].where("bpy.ops.petct.ct_preset_add()")


def locate_name_field():
    """The dialog's Name field: one row above its OK button, which is the dialog's wide
    accent-blue button near the add button (found in a screenshot)."""
    x, y = S["plus"]
    ok = d.find_bar(d.read_screen(d.window_shot("preset_add_dialog")), d.accent_blue,
                    (x - 320, y - 40, x + 40, y + 90))
    d.RESULT.setdefault("dialog_ok_button", []).append(ok)
    S["name_field"] = ((ok[0] + ok[2]) // 2 - 15, ok[1] - 22) if ok else None


def name_field():
    return S["name_field"] or (S["plus"][0] - 58, S["plus"][1] + 9)


PRESETS = [
    # The CT preset menu (left of its add button); shipped presets first: Bone's key applies it.
    named(remember_plus, "plus"),
    *attempt([*click(plus_offset(-90, 0), "preset_menu", after=1.0), shot("preset_menu_open", redraws=0),
              key("b", name="preset_bone")], lambda: _p().ct.centre == 641.0, "preset_applied"),
    # Add a user preset: the add button, its dialog's Name field, a name, OK.
    *attempt([*click(button("bpy.ops.petct.ct_preset_add()"), "preset_add", after=1.5),
              named(locate_name_field, "preset_dialog"),
              *click(name_field, "preset_name", after=0.6),
              named(lambda: d.xdotool("type", "--delay", "30", "ui test") and None, "preset_name_type"), pause(0.5),
              key("Return", name="preset_name_end", after=1.0),
              named(lambda: None if os.path.isfile(preset_file()) else d.xdotool("key", "Return"), "preset_ok")],
             lambda: os.path.isfile(preset_file()), "preset_added"),
    record("preset_added", lambda: os.path.isfile(preset_file())),
    # Remove it again (the remove button removes the menu's active preset: the one just added).
    record("preset_menu_label", lambda: bpy.types.PETCT_MT_ct_presets.bl_label),
    *attempt([*click(button("bpy.ops.petct.ct_preset_add(remove_active=True)"), "preset_remove", after=1.0)],
             lambda: not os.path.isfile(preset_file()), "preset_removed"),
    record("preset_removed", lambda: not os.path.isfile(preset_file())),
]

HISTOGRAM = [
    *attempt(click(button("bpy.ops.petct.show_histogram(modality='ct')"), "histogram", after=1.0),
             lambda: "PETCT CT Histogram" in bpy.data.images, "histogram"),
    pause(1.0), shot("sidebar_histogram"),
    record("histogram_image", lambda: "PETCT CT Histogram" in bpy.data.images),
]


def _file_browser():
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "FILE_BROWSER":
                return win, area
    return None, None


def browser_centre():
    win, area = _file_browser()
    region = next(r for r in area.regions if r.type == "WINDOW")
    return d.to_screen(region, win, region.width // 2, region.height // 2)


def import_steps(name: str, cancel: bool):
    """The panel's Import button, Blender's file browser at the CT folder, Enter (imports
    the folder); with `cancel`, Esc while it reads."""
    def count():
        S["studies"] = _volumes()
        S["temp_files"] = set(os.listdir(bpy.app.tempdir)) if bpy.app.tempdir else set()
        S["beside"] = set(os.listdir(os.path.dirname(bpy.data.filepath)))

    def choose():
        win, area = _file_browser()
        d.RESULT.setdefault("file_browser_opened", []).append(area is not None)
        area.spaces.active.params.directory = (LARGE_CT_DIR if cancel else CT_DIR).encode()
        d.window_shot(f"{name}_file_browser")

    def enter():
        d.xdotool("key", "Return")
        return 0.6 if cancel else 0.4

    def escape():
        d.RESULT.setdefault("modal_before_escape", {})[name] = d.modal_operators()
        d.xdotool("key", "Escape")
        return 2.0

    def check():
        temp = set(os.listdir(bpy.app.tempdir)) if bpy.app.tempdir else set()
        beside = set(os.listdir(os.path.dirname(bpy.data.filepath)))
        d.RESULT[name] = {"new_objects": _volumes() - S["studies"], "new_temp_files": sorted(temp - S["temp_files"]),
                          "new_files_beside_blend": sorted(beside - S["beside"])}
    steps = [named(count, f"{name}_count"),
             *attempt(click(button("bpy.ops.petct.import_study()"), name, after=2.0),
                      lambda: _file_browser()[1] is not None, f"{name}_browser"), named(choose, f"{name}_choose"),
             *click(browser_centre, f"{name}_browser_hover", after=0.3)[:1], pause(0.4), named(enter, f"{name}_enter")]
    if cancel:
        steps += [named(escape, f"{name}_escape")]
    else:
        steps += [named(lambda: d.window_shot(f"{name}_running") and None, f"{name}_running"),
                  until(lambda: _volumes() > S["studies"], name, timeout=60)]
    return steps + [named(check, f"{name}_check")]


def select_first_study():
    study = bpy.data.objects["PET/CT Study"]
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = study
    study.select_set(False)   # active, not outlined
    S["vdb_hash"] = vdb_hash()
    return 0.5


def scroll_sidebar():
    """Scroll the sidebar to its end: the Classification and Render panels."""
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    d.xdotool("mousemove", *d.to_screen(ui, win, ui.width // 2, ui.height // 2))
    return 0.4


def classify_button():
    """Blender copies no Python command for the Classify button; it is the right half of
    the row that Denoise starts."""
    return _half_of_denoise_row(0.75)


def denoise_button():
    return _half_of_denoise_row(0.25)


def _half_of_denoise_row(fraction):
    """A point in the Denoise / Classify row (Blender reports both halves as Denoise)."""
    win, _area, ui = d.region_of("VIEW_3D", "UI")
    _x, y = S["map"].where("bpy.ops.petct.denoise()")
    return d.to_screen(ui, win, int(ui.width * fraction), 0)[0], y


def hold_jobs(on: bool):
    """While on, a job's worker waits at its first progress report until Esc cancels it
    (at most 60 s): on this small study a classification can end within the second
    between the click and Esc, and the cancel steps must see a job that is still running.
    The operator, its timer, its progress and Esc run as always."""
    jobs = d.extension_module("addon.core.jobs")
    if on and "progress" not in S:
        S["progress"] = jobs.Job.progress

        def held(job, fraction):
            job._cancel.wait(timeout=60)
            S["progress"](job, fraction)
        jobs.Job.progress = held
    elif not on and "progress" in S:
        jobs.Job.progress = S.pop("progress")


def job(label: str, command: str, point=None):
    """Click a job's button, see its progress, Esc: the study stays as it was."""
    short = command.split(".")[-1].split("(")[0]

    def running():
        d.screenshot(f"{short}_running", redraws=0)
        d.RESULT.setdefault("jobs_running", {})[label] = d.modal_operators()
        d.xdotool("mousemove", *over_viewport())
        return 0.3

    def check():
        obj = d.study()
        d.RESULT.setdefault("cancelled_jobs", {})[label] = {
            "vdb_unchanged": vdb_hash() == S["vdb_hash"], "regions": len(obj.petct.lh_regions),
            "grids": sorted(g.name for g in obj.data.grids)}
    op_id = "PETCT_OT_" + short
    return [named(lambda: hold_jobs(True), f"{short}_hold"),
            *attempt(click(point or button(command), short, after=0.5), lambda: op_id in d.modal_operators(), short),
            named(running, f"{short}_running"),
            *attempt([key("Escape", name=f"{short}_escape", after=0.5)], lambda: op_id not in d.modal_operators(),
                     f"{short}_escape", timeout=5.0),
            named(check, f"{short}_check"), named(lambda: hold_jobs(False), f"{short}_release")]


def drop():
    """What Blender does on a drop: the FileHandler's poll, then its import operator with
    the dropped path (a real X drag source is not available on this virtual screen)."""
    S["studies"] = _volumes()
    with d.override():
        d.RESULT["drop_poll"] = bool(bpy.types.PETCT_FH_import.poll_drop(bpy.context))
        d.RESULT["drop_result"] = sorted(bpy.ops.petct.import_study("INVOKE_DEFAULT", filepath=DROP_FILE))
    return 1.0


STEPS = [setup, tabs, *map_sidebar("petct_tab"), *EDITS, *PRESETS, *HISTOGRAM,
         *import_steps("imported", cancel=False), *import_steps("cancelled_import", cancel=True),
         select_first_study, scroll_sidebar, pause(0.2),
         named(lambda: d.xdotool("click", "--repeat", "80", "--delay", "10", "5") and None, "scroll"), pause(1.0),
         *map_sidebar("scrolled", right_end=False), *CLIP,
         *job("Classify (LH)", "bpy.ops.petct.classify_lh()", classify_button), *job("Denoise", "bpy.ops.petct.denoise()", denoise_button),
         # A classification run to its end: the LH regions and the LH histogram image in the panel.
         *click(classify_button, "classify_full", after=1.0),
         until(lambda: len(_p().lh_regions) > 0 and "PETCT_OT_classify_lh" not in d.modal_operators(),
               "classified", timeout=240),
         pause(1.5), shot("sidebar_classified"), named(lambda: hidden_shot("classified_hidden"), "classified_hidden"),
         record("classified", lambda: {"regions": len(_p().lh_regions), "lh_enabled": _p().lh_enabled,
                                       "image": _p().lh_image.name if _p().lh_image else "",
                                       "tracked_on": json.loads(_p().lh_record or "{}").get("tracked_on")}),
         drop, until(lambda: _volumes() > S["studies"], "dropped", timeout=60),
         record("dropped", lambda: _volumes() - S["studies"]), shot("after_drop")]
d.run(STEPS[:int(os.environ.get("PETCT_UI_STEPS", len(STEPS)))])
