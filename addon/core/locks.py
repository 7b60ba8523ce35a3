"""One writer per study: every command that writes a study's .blend (and its VDB) holds a lock
file beside it from reading the study to saving it, so that two runs at once cannot both read
it, each add a segment and leave one of them lost, nor leave a .blend and a VDB from two
imports. A second writer waits a bounded time (PETCT_LOCK_WAIT_S, default 120 s), then refuses
in one line. A lock is stale, and taken over, when its process no longer runs on this machine,
or, written on another machine (a shared folder), when it is older than STALE_S."""
from __future__ import annotations

import contextlib
import json
import os
import socket
import time

from .errors import InputError
from .limits import printable

SUFFIX = ".petct-lock"
_held: set = set()             # the locks this process holds: a command inside another takes it again
STALE_S = 6 * 3600.0          # a lock from another machine that old: its command is gone
POLL_S = 0.2


def lock_path(blend: str) -> str:
    folder, name = os.path.split(os.path.abspath(blend))
    return os.path.join(folder, f".{name}{SUFFIX}")


def wait_s() -> float:
    try:
        value = float(os.environ.get("PETCT_LOCK_WAIT_S", "120"))
    except ValueError:
        raise InputError("PETCT_LOCK_WAIT_S must be a number of seconds") from None
    if not (0.0 <= value <= 86400.0):
        raise InputError("PETCT_LOCK_WAIT_S must be between 0 and 86400 seconds")
    return value


def _holder(path: str) -> dict | None:
    try:
        with open(path, encoding="utf-8") as f:
            return json.loads(f.read(4096))
    except (OSError, ValueError):
        return None


def _is_stale(path: str) -> bool:
    holder = _holder(path)
    try:
        age = time.time() - os.stat(path).st_mtime
    except OSError:
        return False                       # gone meanwhile: the next try takes it
    if not isinstance(holder, dict):
        return age > 10.0                  # a lock being written is a fraction of a second old
    if holder.get("host") != socket.gethostname():
        return age > STALE_S
    try:
        os.kill(int(holder.get("pid", -1)), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, ValueError, OverflowError):
        return False
    return False


def _try_take(path: str) -> bool:
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}, f)
    return True


@contextlib.contextmanager
def study_lock(blend: str):
    """Hold the study's lock for the block (see the module); refuses after wait_s()."""
    path = lock_path(blend)
    if path in _held or not os.path.isdir(os.path.dirname(path)):
        yield                              # ours already, or no folder yet (the command's checks report it)
        return
    deadline = time.monotonic() + wait_s()
    while not _try_take(path):
        if _is_stale(path):
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
            continue
        if time.monotonic() >= deadline:
            holder = _holder(path) or {}
            raise InputError(f"another PET/CT Fusion command (process {holder.get('pid', '?')}) is writing "
                             f"{printable(os.path.basename(blend))}; try again when it is done (or, if none "
                             f"runs, remove {printable(path)})")
        time.sleep(POLL_S)
    _held.add(path)
    try:
        yield
    finally:
        _held.discard(path)
        if (_holder(path) or {}).get("pid") == os.getpid():
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
