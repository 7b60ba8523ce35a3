"""Reports where a user sees them: Blender's own report system (the status bar, the Info log,
and a popup for errors), from anywhere, the render thread included.

An operator reports through self.report; code that runs outside one (a render handler in the
render thread, a load handler, a timer) posts here instead: the message waits in a queue that
a timer of the main loop hands to PETCT_OT_report, a modal operator whose report Blender
treats as any operator's. In background mode (`blender -b`, the CLI) there is no status bar:
the message goes to standard error at once.
"""
from __future__ import annotations

import collections
import sys

import bpy

LEVELS = ("INFO", "WARNING", "ERROR")
DRAIN_S = 0.2
_queue: collections.deque = collections.deque()     # (level, message); appends are thread-safe
delivered: list = []                                 # what became a report this session (tests)


def post(level: str, message: str):
    """Report `message` at `level` (INFO, WARNING, ERROR) from any thread."""
    if bpy.app.background:
        print(f"PET/CT Fusion: {level.lower()}: {message}", file=sys.stderr, flush=True)
        return
    _queue.append((level, message))


def pending() -> list:
    """The messages not yet handed to Blender (tests)."""
    return list(_queue)


def _drain():
    """Timer: each queued message becomes a report of PETCT_OT_report in the first window,
    run in one of its areas (as an operator the user starts runs: measured, a report of an
    operator started in a window alone reaches the Info log but neither the status bar nor a
    popup)."""
    wm = bpy.context.window_manager
    windows = list(getattr(wm, "windows", []) or [])
    while _queue and windows:
        level, message = _queue.popleft()
        window = windows[0]
        area = max(window.screen.areas, key=lambda a: (a.type == "VIEW_3D", a.width * a.height))
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        with bpy.context.temp_override(window=window, screen=window.screen, area=area, region=region):
            bpy.ops.petct.report("INVOKE_DEFAULT", level=level, message=message)
    return DRAIN_S


class PETCT_OT_report(bpy.types.Operator):
    """Show a PET/CT Fusion message in Blender's reports (status bar, Info log, error popup)"""
    bl_idname = "petct.report"
    bl_label = "PET/CT Report"
    bl_options = {"INTERNAL"}

    level: bpy.props.EnumProperty(items=[(k, k.title(), "") for k in LEVELS], default="INFO",
                                  options={"SKIP_SAVE"})
    message: bpy.props.StringProperty(options={"SKIP_SAVE"})

    def invoke(self, context, event):
        # Reported from the modal step: Blender shows a modal operator's reports in the
        # status bar and the Info log, and errors in a popup, as for the user's own operators.
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        delivered.append(self.message)
        self.report({self.level}, self.message)
        return {"CANCELLED"} if self.level == "ERROR" else {"FINISHED"}

    def execute(self, context):
        self.report({self.level}, self.message)
        return {"FINISHED"}


def redraw_views():
    """Tag every 3D viewport for a redraw (its sidebar shows what changed)."""
    for window in getattr(bpy.context.window_manager, "windows", []) or []:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


CLASSES = (PETCT_OT_report,)


def register():
    if not bpy.app.timers.is_registered(_drain):
        bpy.app.timers.register(_drain, first_interval=DRAIN_S, persistent=True)


def unregister():
    if bpy.app.timers.is_registered(_drain):
        bpy.app.timers.unregister(_drain)
    _queue.clear()
