"""The pixel data of a DICOM series' files: uncompressed slices read straight from the file's
end (checked once against pydicom), everything else through pydicom and the decoders the
extension bundles, frames of multi-frame files decoded once; an undecodable transfer
syntax named in one line."""
from __future__ import annotations

import os

import numpy as np

from . import limits
from .errors import InputError


def _pixels(path: str, rows: int, columns: int, where: str) -> np.ndarray:
    import pydicom
    try:
        ds = pydicom.dcmread(path)
        syntax = ds.file_meta.get("TransferSyntaxUID", None) if hasattr(ds, "file_meta") else None
    except Exception as e:  # noqa: BLE001 - a broken file of any kind is the user's to know
        raise InputError(f"{where}: cannot read the file ({type(e).__name__}: {e})") from None
    if "PixelData" not in ds:
        raise InputError(f"{where}: no pixel data")
    try:
        px = ds.pixel_array
    except Exception as e:  # noqa: BLE001
        raise InputError(_undecodable(where, syntax, e)) from None
    if px.shape != (rows, columns):
        raise InputError(f"{where}: pixel data is {px.shape}, the series is {rows}x{columns}")
    return px, ds


def _undecodable(where: str, syntax, error: Exception) -> str:
    """One line on pixel data that could not be decoded: a transfer syntax that no decoder
    here reads is named (the bundled ones read JPEG baseline, extended and lossless, JPEG-LS,
    JPEG 2000 and RLE), anything else is broken data."""
    if syntax is not None and not _decodable(syntax):
        name = getattr(syntax, "name", str(syntax))
        name = str(syntax) if name == str(syntax) else f"{name} ({syntax})"
        return (f"{where}: pixel data compressed as {name}, which no decoder bundled here reads; "
                "export the series uncompressed or as JPEG, JPEG-LS, JPEG 2000 or RLE")
    return f"{where}: pixel data unreadable ({limits.printable(str(error), limit=300)})"


def _decodable(syntax) -> bool:
    """Whether pydicom has a decoder for the syntax here (native, or a plugin installed)."""
    from pydicom.pixels import get_decoder
    if not getattr(syntax, "is_transfer_syntax", False):
        return False        # a syntax newer than this pydicom (JPEG XL) or not one at all
    if not syntax.is_compressed:
        return True
    try:
        return bool(get_decoder(syntax).is_available)
    except (NotImplementedError, ValueError):
        return False


# Uncompressed little-endian syntaxes -> bytes of the PixelData element's header before its
# value (tag and length; explicit VR adds "OW"/"OB" and two reserved bytes).
RAW_SYNTAXES = {"1.2.840.10008.1.2": 8, "1.2.840.10008.1.2.1": 12}
PIXEL_DATA_TAG = b"\xe0\x7f\x10\x00"


def _raw_layout(h):
    """(syntax, numpy dtype, unused high bits) of a header whose pixels can be read as raw
    bytes, or None: an uncompressed little-endian single-sample image."""
    meta = getattr(h, "file_meta", None)
    syntax = str(getattr(meta, "TransferSyntaxUID", "") or "")
    try:
        bits, stored = int(h.BitsAllocated), int(h.BitsStored)
        signed, samples = int(h.PixelRepresentation), int(getattr(h, "SamplesPerPixel", 1) or 1)
    except (AttributeError, TypeError, ValueError):
        return None
    if syntax not in RAW_SYNTAXES or samples != 1 or bits not in (8, 16, 32) or not 0 < stored <= bits:
        return None
    return syntax, np.dtype(f"<{'i' if signed else 'u'}{bits // 8}"), bits - stored


def _raw_pixels(path: str, rows: int, columns: int, layout):
    """The slice's pixels read straight from the end of its file, where an uncompressed
    PixelData element stands last; None when the file does not end so (trailing elements,
    odd padding): the caller then reads it with pydicom."""
    syntax, dtype, unused = layout
    head = RAW_SYNTAXES[syntax]
    nbytes = rows * columns * dtype.itemsize
    with open(path, "rb") as f:
        size = f.seek(0, os.SEEK_END)
        if size < nbytes + head:
            return None
        f.seek(size - nbytes - head)
        blob = f.read(nbytes + head)
    if (len(blob) != nbytes + head or blob[:4] != PIXEL_DATA_TAG
            or int.from_bytes(blob[head - 4:head], "little") != nbytes
            or (head == 12 and blob[4:6] not in (b"OW", b"OB"))):
        return None
    px = np.frombuffer(blob, dtype, count=rows * columns, offset=head).reshape(rows, columns)
    if unused:   # as pydicom does: the bits above BitsStored cleared, or the sign extended
        px = np.right_shift(np.left_shift(px, unused), unused)
    return px


class FrameReader:
    """Pixel data of single-frame files and of frames of multi-frame files (decoded once).

    Uncompressed slices are read as raw bytes (_raw_pixels) once the series' first slice
    read that way equals pydicom's decoding of it; pydicom's per-file parse and pixel
    handlers took two thirds of a 512x512x300 import. Any other file goes through pydicom."""

    def __init__(self, rows, columns, ref=None):
        self.rows, self.columns = rows, columns
        self.cached_path, self.cached = None, None
        self.layout = _raw_layout(ref) if ref is not None else None
        self.checked = False

    def read(self, source, where, header=None):
        if isinstance(source, str):
            px = self._raw(source, where, header)
            return px if px is not None else _pixels(source, self.rows, self.columns, where)[0]
        path, frame = source
        if self.cached_path != path:
            import pydicom
            try:
                ds = pydicom.dcmread(path)
            except Exception as e:  # noqa: BLE001
                raise InputError(f"{where}: cannot read the file ({type(e).__name__}: {e})") from None
            try:
                arr = ds.pixel_array
            except Exception as e:  # noqa: BLE001
                raise InputError(_undecodable(where, ds.file_meta.get("TransferSyntaxUID"), e)) from None
            self.cached_path, self.cached = path, arr.reshape((-1, *arr.shape[-2:]))
        if frame >= len(self.cached) or self.cached.shape[1:] != (self.rows, self.columns):
            raise InputError(f"{where}: frame {frame + 1} does not match the series size")
        return self.cached[frame]

    def _raw(self, path, where, header):
        if self.layout is None or (header is not None and _raw_layout(header) != self.layout):
            return None
        try:
            px = _raw_pixels(path, self.rows, self.columns, self.layout)
        except OSError:
            return None
        if px is not None and not self.checked:   # the first slice: pydicom must agree
            decoded = _pixels(path, self.rows, self.columns, where)[0]
            if decoded.dtype != px.dtype or not np.array_equal(decoded, px):
                self.layout = None
                return decoded
            self.checked = True
        return px
