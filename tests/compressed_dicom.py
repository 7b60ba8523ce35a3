"""Compressed copies of real DICOM series, one per transfer syntax, for the tests and
bench/import: the IBSI CT and PET re-encoded by pydicom's own encoders where pydicom has one
(RLE, JPEG-LS, JPEG 2000, deflate, big endian by swapping the pixel bytes) and by
imagecodecs (libjpeg-turbo 3, test-only) for the JPEG family, which pydicom cannot write.
Lossy JPEG needs fewer stored bits than the 16 of these series: the slice is re-stored with 12
(JPEG extended) or 8 bits (JPEG baseline) first, as scanners store 12-bit CT, with the rescale
that keeps its values. imagecodecs also decodes every JPEG it wrote: an independent decoder
for the lossy ones."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Syntax:
    name: str            # pydicom.uid attribute
    encoder: str         # "pydicom", "swap" (big endian) or "imagecodecs"
    lossless: bool
    bits: int = 16       # stored bits the syntax takes (the slice is re-stored first when fewer)
    options: tuple = ()  # encoder keywords


SYNTAXES = (
    Syntax("JPEGLosslessSV1", "imagecodecs", True, options=(("lossless", True), ("predictor", 1))),
    Syntax("JPEGLossless", "imagecodecs", True, options=(("lossless", True), ("predictor", 6))),
    Syntax("JPEGLSLossless", "pydicom", True),
    Syntax("RLELossless", "pydicom", True),
    Syntax("JPEG2000Lossless", "pydicom", True),
    Syntax("DeflatedExplicitVRLittleEndian", "pydicom", True),
    Syntax("ExplicitVRBigEndian", "swap", True),
    Syntax("JPEGLSNearLossless", "pydicom", False, options=(("jls_error", 2),)),
    Syntax("JPEG2000", "pydicom", False, options=(("j2k_cr", [20]),)),
    Syntax("JPEGExtended12Bit", "imagecodecs", False, bits=12, options=(("level", 95),)),
    Syntax("JPEGBaseline8Bit", "imagecodecs", False, bits=8, options=(("level", 95),)),
)
BY_NAME = {s.name: s for s in SYNTAXES}
NEAR_LOSSLESS_ERROR = 2     # JPEG-LS NEAR: every stored value within 2 of the original, by definition


def uid(syntax: Syntax):
    import pydicom.uid
    return getattr(pydicom.uid, syntax.name)


def restore_bits(ds, bits: int):
    """The slice stored with `bits` unsigned bits and a rescale that keeps its values: 12-bit
    CT with intercept -1024 as scanners store it, else the slice's range over the stored
    values (an 8-bit copy keeps its values to 1/255 of that range)."""
    values = ds.pixel_array.astype(np.float64) * float(getattr(ds, "RescaleSlope", 1)) \
        + float(getattr(ds, "RescaleIntercept", 0))
    if bits == 12 and str(getattr(ds, "Modality", "")) == "CT":
        lo, slope = -1024.0, 1.0
    else:
        lo = float(values.min())
        slope = (float(values.max()) - lo) / (2 ** bits - 1) or 1.0
    stored = np.clip(np.round((values - lo) / slope), 0, 2 ** bits - 1).astype(np.uint8 if bits == 8 else np.uint16)
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = (8 if bits == 8 else 16), bits, bits - 1, 0
    ds.RescaleSlope, ds.RescaleIntercept = f"{slope:.10g}", f"{lo:.10g}"
    for tag in ("SmallestImagePixelValue", "LargestImagePixelValue", "PixelPaddingValue"):
        if tag in ds:
            delattr(ds, tag)
    ds.PixelData = stored.tobytes()
    return ds


def write_series(src_folder: str, dst_folder: str, syntax: Syntax) -> str:
    """Every slice of the series in src_folder written to dst_folder in `syntax`."""
    import pydicom
    os.makedirs(dst_folder, exist_ok=True)
    for name in sorted(os.listdir(src_folder)):
        src = os.path.join(src_folder, name)
        if not os.path.isfile(src):
            continue
        ds = pydicom.dcmread(src)
        if syntax.bits < int(ds.BitsStored):
            restore_bits(ds, syntax.bits)
        big_endian = ENCODERS[syntax.encoder](ds, syntax)
        pydicom.dcmwrite(os.path.join(dst_folder, name), ds, enforce_file_format=True,
                         **({"little_endian": False, "implicit_vr": False} if big_endian else {}))
    return dst_folder


def _pydicom(ds, syntax: Syntax):
    import pydicom.uid
    target = uid(syntax)
    if target == pydicom.uid.DeflatedExplicitVRLittleEndian:
        ds.file_meta.TransferSyntaxUID = target      # dcmwrite deflates the dataset
        return
    ds.compress(target, encoding_plugin="pydicom" if target == pydicom.uid.RLELossless else "",
                **dict(syntax.options))


def _swap(ds, syntax: Syntax):
    """Explicit VR big endian: the pixel bytes swapped here (pydicom writes OW values as given)."""
    import pydicom.uid
    arr = ds.pixel_array
    ds.PixelData = arr.astype(arr.dtype.newbyteorder(">")).tobytes()
    ds["PixelData"].VR = "OW"
    ds.file_meta.TransferSyntaxUID = pydicom.uid.ExplicitVRBigEndian
    return True


def _imagecodecs(ds, syntax: Syntax):
    import imagecodecs
    from pydicom.encaps import encapsulate
    arr = ds.pixel_array
    if arr.dtype.kind == "i":          # lossless JPEG stores the two's-complement bit pattern
        arr = arr.view(np.dtype(f"u{arr.dtype.itemsize}"))
    options = dict(syntax.options)
    bits = int(ds.BitsStored)
    frame = imagecodecs.jpeg8_encode(np.ascontiguousarray(arr), bitspersample=bits, **options)
    ds.PixelData = encapsulate([frame])
    ds["PixelData"].VR = "OB"
    ds["PixelData"].is_undefined_length = True
    ds.file_meta.TransferSyntaxUID = uid(syntax)
    if not syntax.lossless:
        ds.LossyImageCompression = "01"


ENCODERS = {"pydicom": _pydicom, "swap": _swap, "imagecodecs": _imagecodecs}


def independent_values(path: str) -> np.ndarray:
    """The stored values of a JPEG file as imagecodecs (libjpeg-turbo) decodes it: a second
    decoder for the lossy syntaxes, which may round differently (a stored value or so)."""
    import imagecodecs
    import pydicom
    from pydicom.encaps import generate_frames
    ds = pydicom.dcmread(path)
    return imagecodecs.jpeg8_decode(next(generate_frames(ds.PixelData)))
