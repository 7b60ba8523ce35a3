"""What a read may touch and take: regular files only, detached data inside its header's
folder, sizes a header declares checked against the file and a memory budget before any
allocation, and text from files or headers made printable before it reaches a message.

One place for these rules, so that every reader (DICOM, NIfTI, NRRD, TIFF, VDB) applies
the same ones.
"""
from __future__ import annotations

import os
import stat

from .errors import InputError

BUDGET_ENV = "PETCT_MEMORY_BUDGET_MB"   # tests and shared machines set a smaller budget
BUDGET_FRACTION = 0.6                   # of the memory available when the read starts
FALLBACK_AVAILABLE_BYTES = 8 << 30
MAX_NAME_CHARS = 120


def available_bytes() -> int:
    """The memory the system says is available now (Linux MemAvailable), else the
    physical memory, else 8 GiB."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return FALLBACK_AVAILABLE_BYTES


def memory_budget_bytes() -> int:
    """The most one import may allocate for its volumes: a fraction of what is available
    (or PETCT_MEMORY_BUDGET_MB)."""
    value = os.environ.get(BUDGET_ENV)
    if value:
        try:
            return max(1, int(float(value) * (1 << 20)))
        except ValueError:
            pass
    return int(BUDGET_FRACTION * available_bytes())


def check_allocation(shape, what: str, bytes_per_voxel: int = 4, copies: int = 1):
    """Refuse a volume whose declared size would exceed the memory budget, before any
    allocation (a 1 KB header can claim terabytes)."""
    n = 1
    for s in shape:
        n *= max(0, int(s))
    need = n * bytes_per_voxel * copies
    budget = memory_budget_bytes()
    if need > budget:
        dims = "x".join(str(int(s)) for s in shape)
        raise InputError(f"{what} declares {dims} voxels ({need / 2**30:.1f} GiB as float32), more than "
                         f"the memory budget of this machine ({budget / 2**30:.1f} GiB); "
                         "is the header broken, or the machine too small for this scan?")
    return n


def require_regular_file(path: str, what: str):
    """Only regular files are opened: a FIFO blocks a read forever, a device never ends."""
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        raise InputError(f"cannot read {what} {printable(path)}: {os.strerror(e.errno).lower()}") from None
    if not stat.S_ISREG(mode):
        raise InputError(f"{what} {printable(path)} is not a regular file (a FIFO, device, socket or "
                         "folder); it is not read")


def is_regular_file(path: str) -> bool:
    try:
        return stat.S_ISREG(os.stat(path).st_mode)
    except OSError:
        return False


def require_inside(path: str, folder: str, what: str, allow_outside: bool = False) -> str:
    """A file a header points to must lie in the header's folder or below it, so that a
    shared study cannot carry an arbitrary local file as voxels."""
    real, base = os.path.realpath(path), os.path.realpath(folder)
    if not allow_outside and os.path.commonpath([real, base]) != base:
        raise InputError(f"{what} {printable(path)} lies outside the header's folder; detached data "
                         "is read from the header's folder only (allow_outside_data to override)")
    return real


def check_file_holds(path: str, nbytes: int, what: str):
    """The file must hold at least the bytes its header declares (uncompressed data)."""
    size = os.path.getsize(path)
    if size < nbytes:
        raise InputError(f"{what} {printable(path)} holds {size} bytes, its header declares {nbytes}: "
                         "the file is truncated or the header is wrong")


def printable(text, limit: int = MAX_NAME_CHARS) -> str:
    """Text for a message: control characters escaped (a newline in a file name must not
    forge a second message line), long names shortened in the middle."""
    out = "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in str(text))
    if len(out) > limit:
        half = limit // 2 - 2
        out = f"{out[:half]}...{out[-half:]}"
    return out


class WalkLimits:
    """How far a search of a folder goes: its depth (folders below the one chosen), the
    files it opens and the seconds it takes. Hidden folders and files ('.' first: a home
    folder's .config, .cache, .local with its Python packages) are never entered."""

    def __init__(self, depth: int = 8, files: int = 50_000, seconds: float = 60.0):
        self.depth, self.files, self.seconds = depth, files, seconds


IMPORT_WALK = WalkLimits()                                   # an import: a whole study folder
BROWSE_WALK = WalkLimits(depth=4, files=3_000, seconds=2.0)   # the file browser's series menus


def walk_files(top: str, limits: WalkLimits):
    """Regular and other files under `top`, sorted folder by folder, within the limits.
    Yields paths; returns (by StopIteration) (folders seen, hidden entries skipped, the limit
    that stopped the walk or None)."""
    import time
    deadline = time.monotonic() + limits.seconds
    folders, hidden, count = 0, 0, 0
    for folder, dirs, files in os.walk(top):
        depth = os.path.relpath(folder, top).count(os.sep) + (folder != top)
        folders += 1
        hidden += sum(1 for d in dirs if d.startswith(".")) + sum(1 for f in files if f.startswith("."))
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")) if depth < limits.depth else []
        for name in sorted(f for f in files if not f.startswith(".")):
            if count >= limits.files:
                return folders, hidden, f"{limits.files} files"
            if time.monotonic() > deadline:
                return folders, hidden, f"{limits.seconds:g} s"
            count += 1
            yield os.path.join(folder, name)
    return folders, hidden, None
