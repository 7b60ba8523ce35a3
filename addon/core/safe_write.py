"""Writes that never replace a good file with a bad one (one helper for every writer).

Every output is written to a temporary file in its target folder, flushed and fsynced,
checked (size, and a read-back of the format's own structure: a PNG's header and end
chunk, a .blend's end block, a VDB's grids, an MP4's movie header), and only then
renamed over the final name; the folder is fsynced after the rename. Any failure (a
full disk, an I/O error, a library that wrote a short file without saying so) is an
InputError naming the file, the temporary file is removed, and whatever was at the
final name before is untouched. Temporary names carry a random token and the suffix
TEMP_MARK, so the command removes only what it created.
"""
from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import secrets
import struct

from .errors import InputError
from .limits import printable

TEMP_MARK = ".petct-part"
_DOUBLE_SUFFIXES = (".nii.gz", ".tar.gz")


def split_suffix(name: str) -> tuple[str, str]:
    """('study', '.nii.gz') and ('frame_0001', '.png'): the suffix a writer picks its format by."""
    lower = name.lower()
    for suffix in _DOUBLE_SUFFIXES:
        if lower.endswith(suffix):
            return name[:-len(suffix)], name[-len(suffix):]
    return os.path.splitext(name)


def temp_path(final: str) -> str:
    """A fresh hidden name beside `final` with the same suffix (writers go by the suffix)."""
    folder, name = os.path.split(os.path.abspath(final))
    stem, suffix = split_suffix(name)
    return os.path.join(folder, f".{stem}.{secrets.token_hex(4)}{TEMP_MARK}{suffix}")


def is_temp_name(name: str) -> bool:
    return TEMP_MARK in name and name.startswith(".")


def describe(err: BaseException) -> str:
    """A short reason for an OS error: 'no space left on device' rather than a traceback."""
    if isinstance(err, OSError) and err.errno is not None:
        return os.strerror(err.errno).lower()
    return str(err) or type(err).__name__


def fsync_file(path: str):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(folder: str):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return   # some systems cannot open folders; the rename itself is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def replacing(final: str, verify=None, what: str = "file"):
    """Yield a temporary path to write `final`'s content to; then fsync it, run
    verify(tmp) (raises on a bad file), and rename it over `final`. On any failure the
    temporary file goes and `final` is as it was."""
    final = os.path.abspath(final)
    folder = os.path.dirname(final)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create the folder for {what} {final}: {describe(e)}") from None
    tmp = temp_path(final)
    try:
        yield tmp
        if not os.path.isfile(tmp):
            raise InputError(f"writing {what} {final} failed: nothing was written")
        fsync_file(tmp)
        if os.path.getsize(tmp) == 0:
            raise InputError(f"writing {what} {final} failed: the file is empty (is the disk full?)")
        if verify is not None:
            try:
                verify(tmp)
            except Exception as e:  # noqa: BLE001 - any failure to read it back is a bad file
                reason = describe(e) if isinstance(e, (InputError, ValueError, OSError)) else \
                    "the file read back is incomplete or damaged"
                raise InputError(f"writing {what} {printable(final)} failed: {printable(reason, 200)} "
                                 "(is the disk full?); the previous file is unchanged") from None
        os.replace(tmp, final)
        fsync_folder(folder)
    except OSError as e:
        raise InputError(f"writing {what} {printable(final)} failed: {describe(e)}; "
                         "the previous file is unchanged") from None
    finally:
        with contextlib.suppress(OSError):
            if os.path.lexists(tmp):
                os.remove(tmp)


def write_bytes(final: str, data: bytes, what: str = "file", verify=None):
    """Write bytes through `replacing`: short writes and ENOSPC are errors, not silence."""
    with replacing(final, verify, what) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if os.path.getsize(tmp) != len(data):
            raise OSError(errno.EIO, "short write")


def json_safe(obj):
    """`obj` with every non-finite float as None: JSON has no NaN or infinity (a bare `NaN`
    makes the file unreadable to strict parsers), so a value that is not a number is null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def json_text(obj, **kw) -> str:
    """Strict JSON of `obj` (json_safe first; allow_nan off, so nothing non-finite slips by)."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value):
    """A CSV cell a spreadsheet shows as text: a string (a segment's name) beginning like a
    formula gets a leading apostrophe (OWASP's rule against CSV injection); numbers stay."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def write_json(final: str, obj, what: str = "record"):
    text = json_text(obj, indent=1, sort_keys=True)
    write_bytes(final, text.encode(), what, verify=lambda p: json.loads(open(p, "rb").read()))


# ------------------------------------------------------------ format checks (read-back)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_png(path: str, width: int | None = None, height: int | None = None):
    """The PNG's signature, its IHDR size, and an IEND chunk at its very end."""
    with open(path, "rb") as f:
        head = f.read(24)
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 12))
        tail = f.read(12)
    if head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError("not a complete PNG")
    w, h = struct.unpack(">II", head[16:24])
    if (width is not None and w != width) or (height is not None and h != height):
        raise ValueError(f"PNG is {w}x{h}, expected {width}x{height}")
    if tail[4:8] != b"IEND":
        raise ValueError("the PNG is truncated (no end chunk)")


PNG_MARK = b"Software\x00PET/CT Fusion"   # a tEXt chunk: how a command knows its own images


def png_bytes(rgb8) -> bytes:
    """An 8-bit RGB PNG (rows top to bottom) carrying PNG_MARK, so that the commands later
    recognise their own images: zlib and struct only. Written here rather than through
    Blender's image datablocks, whose creation or removal between two Cycles frames makes
    Cycles prepare the volume again (animate.render_frames keeps its data between frames)."""
    import zlib
    import numpy as np
    h, w, _ = rgb8.shape
    rows = np.zeros((h, 1 + 3 * w), np.uint8)        # each row: filter type 0, then its pixels
    rows[:, 1:] = rgb8.reshape(h, 3 * w)

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    return (PNG_SIGNATURE + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"tEXt", PNG_MARK) + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6)) + chunk(b"IEND", b""))


def is_own_png(path: str) -> bool:
    """A PNG this project wrote (it carries PNG_MARK)."""
    try:
        with open(path, "rb") as f:
            data = f.read(1 << 16)
            if not data.startswith(PNG_SIGNATURE):
                return False
            f.seek(max(0, os.path.getsize(path) - 4096))
            return PNG_MARK in data or PNG_MARK in f.read()
    except OSError:
        return False


def check_blend(path: str):
    """An uncompressed .blend starts with 'BLENDER' and ends with its ENDB block; a
    compressed one (zstd, gzip) is checked by its magic and a nonzero size only."""
    with open(path, "rb") as f:
        head = f.read(12)
        f.seek(0, os.SEEK_END)
        size = f.tell()
        f.seek(max(0, size - 64))
        tail = f.read()
    if head.startswith(b"BLENDER"):
        if b"ENDB" not in tail:
            raise ValueError("the .blend is truncated (no end block)")
    elif not head.startswith((b"\x28\xb5\x2f\xfd", b"\x1f\x8b")):
        raise ValueError("not a .blend file")


def check_npy(path: str):
    import numpy as np
    np.load(path, mmap_mode="r").shape   # the header and the data's full size


def check_mp4(path: str):
    with open(path, "rb") as f:
        data = f.read()
    if b"moov" not in data or b"mvhd" not in data:
        raise ValueError("the MP4 has no movie header")


# ------------------------------------------------------------ outputs against inputs

def same_file(a: str, b: str) -> bool:
    """The same file on disk (real paths, or the same inode where both exist)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path: str, suffixes: tuple[str, ...], inputs=(), flag: str = "--out") -> str:
    """An output name the command may write: its suffix names one of the formats it writes
    (the format follows the name), and it is none of the command's inputs (the study, its
    VDB, the images it reads). Returns the absolute path."""
    _, suffix = split_suffix(os.path.basename(path))
    if suffix.lower() not in suffixes:
        raise InputError(f"{flag} {printable(path)}: the name must end in {' or '.join(suffixes)} "
                         "(the format follows the name)")
    for source in inputs:
        if source and same_file(path, source):
            raise InputError(f"{flag} {printable(path)} is an input of this command "
                             f"({printable(os.path.basename(source))}); choose another name")
    if os.path.isdir(path):
        raise InputError(f"{flag} {printable(path)} is a folder")
    return os.path.abspath(path)


def check_sibling(path: str, is_ours, what: str, inputs=()) -> str:
    """A file the command writes beside its named output (a study's VDB, its LH image):
    it may replace only a file it recognises as its own (`is_ours(path)`), never an input
    or a foreign file that happens to have the name."""
    for source in inputs:
        if source and same_file(path, source):
            raise InputError(f"the {what} {printable(path)} would replace an input of this command; "
                             "choose another --out")
    if os.path.lexists(path) and not is_ours(path):
        raise InputError(f"{printable(path)} exists and was not written by PET/CT Fusion; the {what} "
                         "would replace it: move it or choose another --out")
    return os.path.abspath(path)
