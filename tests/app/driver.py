"""Runs inside the real Blender application (blender-app): steps on timers, real redraws,
screenshots of the virtual screen, input through xdotool, and a JSON result for the test.

An app script (tests/app/scripts/*.py) imports this module, defines steps and calls
run(steps). Each step is a function; it may return a number of seconds to wait before
the next step (Blender keeps drawing and handling events meanwhile). Values a step puts
in RESULT go to $PETCT_APP_OUT/result.json; an exception ends the run with its traceback
recorded there. Blender then quits.
"""
import json
import os
import subprocess
import sys
import time
import traceback

import bpy

OUT = os.environ.get("PETCT_APP_OUT", os.getcwd())
RESULT = {"ok": False, "steps": [], "screenshots": {}}
WATCHDOG_S = float(os.environ.get("PETCT_APP_WATCHDOG_S", 900))


def _watchdog():
    """A script that never gets to run its steps (an error at its top level) must not leave
    Blender open: quit with the result marked failed."""
    RESULT.setdefault("error", f"watchdog: the script did not finish within {WATCHDOG_S:.0f} s")
    finish(False)


bpy.app.timers.register(_watchdog, first_interval=WATCHDOG_S, persistent=True)


def view3d():
    """(window, area, region, space) of the first 3D viewport."""
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                region = next(r for r in area.regions if r.type == "WINDOW")
                return win, area, region, area.spaces.active
    raise RuntimeError("no 3D viewport")


def override():
    win, area, region, _space = view3d()
    return bpy.context.temp_override(window=win, area=area, region=region)


def redraw(iterations: int = 1, kind: str = "DRAW") -> float:
    """Real redraws of the viewport region (Blender's own benchmark); seconds each."""
    with override():
        t = time.perf_counter()
        bpy.ops.wm.redraw_timer(type=kind, iterations=iterations)
        return (time.perf_counter() - t) / iterations


def region_rect(region, win) -> list:
    """The region as (x, y, width, height) in screen pixels, y from the top."""
    return [region.x, win.height - region.y - region.height, region.width, region.height]


def screenshot(name: str, redraws: int = 1) -> str:
    """Redraw the window, then grab the whole virtual screen; records the viewport's
    rectangle with it."""
    if redraws:
        redraw(redraws, "DRAW_WIN_SWAP")
    path = os.path.join(OUT, f"{name}.png")
    subprocess.run(["screenshot", path], check=True)
    win, _area, region, _space = view3d()
    RESULT["screenshots"][name] = {"path": path, "viewport": region_rect(region, win),
                                   "window": [win.width, win.height]}
    return path


def window_shot(name: str) -> str:
    """The whole screen as it is (no redraw: another editor may fill the window)."""
    path = os.path.join(OUT, f"{name}.png")
    subprocess.run(["screenshot", path], check=True)
    RESULT["screenshots"][name] = {"path": path}
    return path


def modal_operators() -> list:
    """The modal operators running in the window (a job, an import), by idname."""
    win = bpy.context.window_manager.windows[0]
    return [op.bl_idname for op in getattr(win, "modal_operators", [])]


def xdotool(*args):
    subprocess.run(["xdotool", *map(str, args)], check=True)


def to_screen(region, win, x, y):
    """Region coordinates (from its bottom left) to screen coordinates (from the top left)."""
    return region.x + x, win.height - (region.y + y)


def study():
    return next(o for o in bpy.data.objects if o.type == "VOLUME" and o.petct.is_study)


def frame_study(obj=None):
    obj = obj or study()
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    with override():
        bpy.ops.view3d.view_selected()


def plain_viewport(shading: str = "SOLID"):
    """A black background and no overlays: the viewport shows the study alone."""
    _win, _area, _region, space = view3d()
    space.shading.type = shading
    if shading == "SOLID":
        space.shading.background_type = "VIEWPORT"
        space.shading.background_color = (0.0, 0.0, 0.0)
    space.overlay.show_overlays = False
    space.show_gizmo = False
    space.show_region_toolbar = False
    space.show_region_ui = False
    space.show_region_header = False
    space.show_region_tool_header = False


def save_array(name: str, array) -> str:
    import numpy as np
    path = os.path.join(OUT, f"{name}.npy")
    np.save(path, np.asarray(array))
    return path


def finish(ok: bool):
    RESULT["ok"] = ok
    with open(os.path.join(OUT, "result.json"), "w") as f:
        json.dump(RESULT, f, indent=1, default=str)
    sys.stdout.flush()
    bpy.ops.wm.quit_blender()


class Again(float):
    """Returned by a step: run the same step again after this many seconds."""


class Insert(list):
    """Returned by a step: run these steps next (e.g. a retry of an interaction)."""


def run(steps, first_delay: float = 2.0):
    """Run the steps one after another on timers, then quit."""
    queue = list(steps)

    def tick():
        if not queue:
            finish(True)
            return None
        step = queue.pop(0)
        if not RESULT["steps"] or RESULT["steps"][-1]["step"] != step.__name__:
            print(f"[driver] {step.__name__}", file=sys.stderr, flush=True)
        try:
            t = time.perf_counter()
            delay = step()
            RESULT["steps"].append({"step": step.__name__, "seconds": round(time.perf_counter() - t, 3)})
            if isinstance(delay, Again):
                queue.insert(0, step)
            elif isinstance(delay, Insert):
                queue[:0] = list(delay)
                delay = 0.05
        except Exception:
            RESULT["error"] = traceback.format_exc()
            print(RESULT["error"], file=sys.stderr)
            finish(False)
            return None
        return float(delay or 0.05)
    bpy.app.timers.register(tick, first_interval=first_delay)


RAMP_VALUES = [(i / 63) ** 2.2 for i in range(64)]   # even steps in display values


def extension_module(name: str):
    """The extension's module `name` (e.g. "addon.render.preview"), wherever it is installed."""
    return sys.modules[next(m for m in sys.modules if m.endswith(f"petct_fusion.{name}"))]


def preview_module():
    return extension_module("addon.render.preview")


def calibrate_display(name: str = "calibration"):
    """Screenshot a ramp of known linear values drawn through the preview's own composite,
    so the test can decode screenshots to linear RGB (SPEC 7 compares linear values)
    whatever the display encoding of this viewport is (measured here: gamma 2.2, not the
    piecewise sRGB curve that PNG files use)."""
    import gpu
    import numpy as np
    mod = preview_module()
    n = len(RAMP_VALUES)
    px = np.ones((1, n, 4), np.float32)
    px[0, :, :3] = np.array(RAMP_VALUES, np.float32)[:, None]
    texture = gpu.types.GPUTexture((n, 1), format="RGBA32F", data=gpu.types.Buffer("FLOAT", px.size, px.ravel()))
    if hasattr(texture, "filter_mode"):
        texture.filter_mode(False)
    size = 16

    def draw():
        _win, _area, region, _space = view3d()
        gpu.state.viewport_set(0, 0, size * n, size)
        mod.composite(texture, size * n, size)
        gpu.state.viewport_set(0, 0, region.width, region.height)
    handle = bpy.types.SpaceView3D.draw_handler_add(draw, (), "WINDOW", "POST_PIXEL")
    try:
        screenshot(name, redraws=2)
    finally:
        bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
    win, _area, region, _space = view3d()
    RESULT["calibration"] = {"values": RAMP_VALUES,
                             "points": [list(to_screen(region, win, size * i + size // 2, size // 2))
                                        for i in range(n)], "screenshot": name}


def region_of(area_type: str, region_type: str):
    """(window, area, region) of the first such region (e.g. VIEW_3D, UI: the sidebar)."""
    for win in bpy.context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == area_type:
                for region in area.regions:
                    if region.type == region_type:
                        return win, area, region
    raise RuntimeError(f"no {area_type} {region_type} region")


class ButtonMap:
    """Where the sidebar's buttons are, found the way a user could: hover over a point and
    press Ctrl+Shift+C, Blender's own 'copy data path' (a property) or 'copy Python command'
    (an operator button); the clipboard then names the button under the mouse. A step
    function (`step`) probes one point per call, so Blender handles the events in between;
    `found` maps what was copied to the screen points where it was."""

    def __init__(self, points, key: str = "ctrl+shift+c"):
        self.points = list(points)
        self.key = key
        self.found = {}
        self.pending = None

    def step(self):
        wm = bpy.context.window_manager
        if self.pending is not None:
            text = wm.clipboard.strip()
            if text:
                self.found.setdefault(text, []).append(self.pending)
        if not self.points:
            self.pending = None
            xdotool("keyup", "ctrl", "shift", "alt")   # no modifier left held for the next click
            return None
        self.pending = self.points.pop(0)
        wm.clipboard = ""
        xdotool("mousemove", *self.pending)
        xdotool("key", self.key)
        return Again(0.04)

    def where(self, text: str, exact: bool = True):
        """A point on the button whose copied text is `text` (or contains it): on its
        middle row, halfway between the outermost points found there (away from a number
        field's arrows at its ends and from a neighbouring icon button)."""
        for found, pts in self.found.items():
            if found == text or (not exact and text in found):
                ys = sorted({y for _x, y in pts})
                y = ys[(len(ys) - 1) // 2]
                xs = [px for px, py in pts if py == y]
                return (min(xs) + max(xs)) // 2, y
        raise KeyError(f"no button {text!r} found; found: {sorted(self.found)}")


def sidebar_points(step: int = 10, fractions=(0.3, 0.62, 0.85)):
    """Screen points over the sidebar, row by row."""
    win, _area, region = region_of("VIEW_3D", "UI")
    pts = []
    for y in range(region.height - 8, 8, -step):
        for f in fractions:
            pts.append(to_screen(region, win, int(region.width * f), y))
    return pts


def read_screen(path: str):
    """A screenshot as a numpy array (height, width, 3), row 0 at the top, values 0-1."""
    import numpy as np
    image = bpy.data.images.load(path, check_existing=False)
    try:
        w, h = image.size
        px = np.empty(w * h * image.channels, np.float32)
        image.pixels.foreach_get(px)
        return px.reshape(h, w, image.channels)[::-1, :, :3]
    finally:
        bpy.data.images.remove(image)


def find_bar(image, mask_fn, area, min_run: int = 60):
    """The box (x0, y0, x1, y1) of the rows inside `area` (x0, y0, x1, y1, screen) whose
    mask_fn pixels run at least min_run wide (a wide button, not an icon), or None."""
    import numpy as np
    ax0, ay0, ax1, ay1 = area
    mask = mask_fn(image[ay0:ay1, ax0:ax1])
    rows = []
    for r, line in enumerate(mask):
        edges = np.flatnonzero(np.diff(np.r_[0, line.astype(np.int8), 0]))
        runs = edges.reshape(-1, 2) if len(edges) else np.zeros((0, 2), int)
        wide = [(a, b) for a, b in runs if b - a >= min_run]
        if wide:
            rows.append((r, wide[0]))
    if not rows:
        return None
    return (int(ax0 + rows[0][1][0]), int(ay0 + rows[0][0]), int(ax0 + rows[0][1][1]), int(ay0 + rows[-1][0]))


def accent_blue(px):
    """Blender's default theme accent (a dialog's default button, a selected item)."""
    return (px[..., 2] > 0.6) & (px[..., 0] < 0.45) & (px[..., 1] > 0.35) & (px[..., 1] < 0.65)


def preview_offscreen(name: str):
    """The preview of the viewport's own view and projection matrices, offscreen, RGBA,
    saved as an array under `name` in RESULT["offscreen"]."""
    import numpy as np
    mod = preview_module()
    _win, _area, region, space = view3d()
    rv3d = space.region_3d
    obj = study()
    view = mod.View(np.array(rv3d.view_matrix), np.array(rv3d.window_matrix), space.clip_start,
                    space.clip_end, not rv3d.is_perspective)
    textures = mod.study_textures(obj, obj.petct.preview_bits)
    w, h = region.width, region.height
    target = mod.Target(w, h, "RGBA32F")
    try:
        target.draw(textures, obj.petct.to_params(), view, "full", **mod._draw_options(obj))
        px = mod.buffer_array(target.offscreen.texture_color.read()).reshape(h, w, 4)[::-1]
    finally:
        target.free()
    RESULT.setdefault("offscreen", {})[name] = save_array(name, px)


def drop_viewport_targets():
    """Free the preview's viewport targets: the next frame draws into a new one."""
    state = preview_module()._state
    for target in state["targets"].values():
        target.free()
    state["targets"].clear()
    state["interactive"].clear()
    state["refined"].clear()


def preview_case(name: str, redraws: int):
    """Background (all as it is but the preview's composite), study and offscreen of the
    current view, and the preview's last frame: the test composites the offscreen over the
    background and compares it with the screenshot."""
    mod = preview_module()
    composite = mod.viewport.composite   # where the draw handler looks it up
    mod.viewport.composite = lambda *args, **kw: None
    try:
        screenshot(f"{name}_background", redraws=redraws)
    finally:
        mod.viewport.composite = composite
    screenshot(name, redraws=redraws)
    preview_offscreen(name)
    RESULT.setdefault("last_frames", {})[name] = mod.last_frame()


def report_log() -> list:
    """Blender's report log (the Info editor's lines), read as a user could: an area switched
    to the Info editor, select all, copy, then the clipboard. The area is switched back."""
    win, area, region, _space = view3d()
    old = area.type
    area.type = "INFO"
    try:
        info_region = next(r for r in area.regions if r.type == "WINDOW")
        with bpy.context.temp_override(window=win, area=area, region=info_region):
            bpy.context.window_manager.clipboard = ""
            bpy.ops.info.select_all(action="SELECT")
            bpy.ops.info.report_copy()
        return [line for line in bpy.context.window_manager.clipboard.splitlines() if line.strip()]
    finally:
        area.type = old


# Keys by keycode: this X server's keymap gives F12 a CTRL+ALT type, and xdotool's "F12" then
# presses Alt with it (Alt+F12 is Blender's sequencer render: "No sequencer scene to render").
KEYCODES = {"F3": 69, "F12": 96}


def press(key: str, ctrl: bool = False):
    """A function key by its keycode (see KEYCODES), with Ctrl held if asked."""
    code = str(KEYCODES[key])
    xdotool(*(["keydown", "ctrl", "key", code, "keyup", "ctrl"] if ctrl else ["key", code]))


def status_bar_shot(name: str) -> str:
    """The screen after a redraw of the window, with the status bar's rectangle (the window's
    bottom 26 px) recorded."""
    with bpy.context.temp_override(window=bpy.context.window_manager.windows[0]):
        bpy.ops.wm.redraw_timer(type="DRAW_WIN_SWAP", iterations=1)
    path = window_shot(name)
    win = bpy.context.window_manager.windows[0]
    RESULT["screenshots"][name]["status_bar"] = [0, win.height - 26, win.width, 26]
    return path


def open_all_panels():
    """Every sub-panel of the extension drawn open: those closed by default are registered
    again without DEFAULT_CLOSED, before the sidebar first draws, so that the controls a test
    drives are on screen. (The defaults themselves: tests/app/test_layout.py.)"""
    panel = extension_module("addon.ui.panel")
    for cls in panel.PANEL_CLASSES:
        if issubclass(cls, bpy.types.Panel) and "DEFAULT_CLOSED" in getattr(cls, "bl_options", set()):
            bpy.utils.unregister_class(cls)
            cls.bl_options = set(cls.bl_options) - {"DEFAULT_CLOSED"}
            bpy.utils.register_class(cls)


def close_render_window():
    """The render window F12 opened, closed as its own close button would."""
    wm = bpy.context.window_manager
    for win in list(wm.windows)[1:]:
        with bpy.context.temp_override(window=win):
            bpy.ops.wm.window_close()
    # No window manager here: the keyboard focus went with the closed window. A click on the
    # top bar's empty stretch gives it back to the main window, as a user's click would.
    xdotool("mousemove", 1250, 13)
    xdotool("click", "1")


# The sidebar opened on the PET/CT tab and shot as "sidebar": steps for run().
def sidebar():
    _win, _area, _region, space = view3d()
    space.show_region_ui = True
    return 0.8


def sidebar_tab():
    _win, _area, ui = region_of("VIEW_3D", "UI")
    ui.active_panel_category = "PET/CT"
    return 1.0


def sidebar_shot():
    screenshot("sidebar", redraws=2)
    return 0.2


SIDEBAR_STEPS = (sidebar, sidebar_tab, sidebar_shot)
