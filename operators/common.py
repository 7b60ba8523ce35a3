"""What the study operators share: the poll, and running long work off the main thread."""
import bpy

from ..addon.core.errors import InputError
from ..addon.core.jobs import Cancelled, Job, run_main_thread_calls
from ..addon.host import reports
from ..addon.scene.study import is_study

POLL_S = 0.2


def report_from_modal(level: str, message: str):
    """A report of a modal step: Blender shows a modal operator's own reports in a popup but
    not in the status bar, so they go through the one path that shows them everywhere
    (addon/host/reports.py; measured in the application)."""
    reports.post(level, message)


def reported(op, work) -> set:
    """Run work(); an input or file error becomes the operator's error report (Cancelled)."""
    try:
        work()
    except (InputError, OSError) as e:
        op.report({"ERROR"}, str(e))
        return {"CANCELLED"}
    return {"FINISHED"}


class StudyOperator:
    """Poll for operators that act on the active PET/CT study object; each is an edit of
    the study, so it registers for the redo panel and undo."""
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return is_study(context.active_object)


class JobOperator(StudyOperator):
    """A study operator whose computation runs in a worker thread (core/jobs.py) from the
    UI, with progress in the status bar; Esc cancels and leaves the study as it was.
    Scripts and background mode run it in place (execute). Subclasses define
    prepare(context) -> work(progress) (reads bpy on the main thread), apply(context,
    result) -> {"FINISHED"} (writes bpy on the main thread) and `what` for reports."""
    what = "the job"
    _job = None
    _timer = None

    def execute(self, context):
        wm = context.window_manager
        wm.progress_begin(0, 100)
        try:
            work = self.prepare(context)
            result = work(lambda f: wm.progress_update(int(100 * f)))
            return self.apply(context, result)
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        finally:
            wm.progress_end()

    def invoke(self, context, event):
        if context.window is None or bpy.app.background:
            return self.execute(context)
        try:
            work = self.prepare(context)
        except (InputError, OSError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self._job = Job(work).start()
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(POLL_S, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
        if event.type != "TIMER":
            return {"RUNNING_MODAL"} if job.cancelled else {"PASS_THROUGH"}
        run_main_thread_calls()   # GPU work the job hands to this thread (core/jobs.py)
        wm = context.window_manager
        wm.progress_update(int(100 * job.fraction))
        if not job.done:
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        if job.cancelled or isinstance(job.error, Cancelled):
            report_from_modal("WARNING", f"{self.what} cancelled; the study is unchanged")
            return {"CANCELLED"}
        if job.error is not None:
            report_from_modal("ERROR", f"{self.what} failed: {job.error}")
            return {"CANCELLED"}
        try:
            return self.apply(context, job.result)
        except (InputError, OSError, ValueError) as e:
            report_from_modal("ERROR", str(e))
            return {"CANCELLED"}
