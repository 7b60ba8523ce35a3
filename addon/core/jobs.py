"""Long computations off Blender's main thread, with progress and cancel.

A modal operator starts a Job and polls it from a timer; Esc calls `cancel`, and the
computation stops at its next progress report (it raises Cancelled there). The worker
never touches bpy: the operator applies the result on the main thread, so a cancelled
or failed job changes nothing.
"""
from __future__ import annotations

import queue
import threading

_main_thread_calls: "queue.Queue" = queue.Queue()


def on_main_thread(fn):
    """fn() on the main thread, from any thread: GPU work must run where Blender's GPU
    context lives. From a worker, the call waits until the operator polling the job runs
    it (run_main_thread_calls); on the main thread it runs at once."""
    if threading.current_thread() is threading.main_thread():
        return fn()
    done = threading.Event()
    box = {}

    def call():
        try:
            box["result"] = fn()
        except BaseException as e:  # re-raised in the worker
            box["error"] = e
        finally:
            done.set()
    _main_thread_calls.put(call)
    done.wait()
    if "error" in box:
        raise box["error"]
    return box["result"]


def run_main_thread_calls():
    """Run the calls workers are waiting on (the main thread's poll does this)."""
    while True:
        try:
            call = _main_thread_calls.get_nowait()
        except queue.Empty:
            return
        call()


class Cancelled(Exception):
    """The user cancelled a running job."""


class Job:
    def __init__(self, work):
        """work(progress) -> result; progress(fraction) raises Cancelled once cancelled."""
        self._work = work
        self._cancel = threading.Event()
        self.fraction = 0.0
        self.result = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "Job":
        self._thread.start()
        return self

    def progress(self, fraction: float):
        if self._cancel.is_set():
            raise Cancelled()
        self.fraction = float(min(max(fraction, 0.0), 1.0))

    def _run(self):
        try:
            self.result = self._work(self.progress)
        except BaseException as e:  # reported on the main thread by the operator
            self.error = e

    def cancel(self):
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def done(self) -> bool:
        return self._thread.ident is not None and not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return self.done
