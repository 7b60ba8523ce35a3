"""Long computations off Blender's main thread, with progress and cancel.

A modal operator starts a Job and polls it from a timer; Esc calls `cancel`, and the
computation stops at its next progress report (it raises Cancelled there). The worker
never touches bpy: the operator applies the result on the main thread, so a cancelled
or failed job changes nothing.
"""
from __future__ import annotations

import threading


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
