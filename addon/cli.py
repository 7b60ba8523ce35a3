"""Command line: ``python -m petct_fusion <command>`` and ``blender -b -c petct <command>``.

Both run ``main(argv)``. A bad argument or input prints one line on standard error and
returns a non-zero code; set PETCT_DEBUG=1 to see tracebacks of unexpected errors.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys

from .core import PROG


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{self.prog}: {message}")


class _UsageError(Exception):
    pass


def _size(parser):
    parser.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), help="image size in pixels")


def _look(parser, keys, projections, what: str):
    """The study's look as flags (commands/look.py): `what` says whether they last one run."""
    parser.add_argument("--preset", nargs=2, action="append", default=[], metavar=("MOD", "NAME"),
                        help=f"a shipped TF preset for modality MOD ({', '.join(keys)}), {what} (repeatable)")
    parser.add_argument("--lut", nargs=2, action="append", default=[], metavar=("MOD", "NAME"),
                        help=f"the lookup table of MOD, {what} (repeatable)")
    parser.add_argument("--window", nargs=3, action="append", default=[], metavar=("MOD", "LOW", "HIGH"),
                        help=f"the LUT window of MOD in its units (HU, SUVbw), {what} (repeatable)")
    parser.add_argument("--fusion-ratio", type=float, metavar="R", help=f"PET's weight 0-1, {what}")
    parser.add_argument("--mr-weight", type=float, metavar="W", help=f"the MR's share 0-1, {what}")
    parser.add_argument("--projection", choices=projections,
                        help="how a ray becomes a pixel: composite (emission-absorption), mip, minip or mean of "
                             "each modality's values along the ray (engines preview and reference; auto picks the "
                             f"preview), {what}")


def _look_of(args):
    from .commands.look import Look
    windows = []
    for key, low, high in args.window:
        try:
            windows.append((key, float(low), float(high)))
        except ValueError:
            raise _UsageError(f"{PROG}: --window {key}: LOW and HIGH must be numbers") from None
    return Look([tuple(p) for p in args.preset], [tuple(x) for x in args.lut], windows, args.fusion_ratio,
                args.mr_weight, args.projection, getattr(args, "view", None) if args.command == "look" else None)


def build_parser() -> argparse.ArgumentParser:
    # Here, not at the top: registration imports this module when Blender starts.
    from .core.lh import METHODS as LH_METHODS
    from .core.modality import IMAGES
    from .core.modality import KEYS as MODALITY_KEYS
    from .core.camera import PIXELS
    from .core.animation import KINDS as ANIMATION_KINDS
    from .core.slicing import VIEWS
    from .core.transfer import PROJECTIONS
    from .core import engines
    p = _Parser(prog=PROG, description="PET/CT Fusion: import, render and explore fused PET/CT studies.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    d = sub.add_parser("demo", help="digital NEMA phantom -> DICOM -> VDB -> Cycles and reference renders")
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    _size(d)
    d.add_argument("--samples", type=int, default=64, help="Cycles samples (default 64)")
    d.add_argument("--ct-spacing", type=float, default=1.0, help="phantom CT voxel size in mm")
    d.add_argument("--engine", choices=engines.choices(only=("cycles", "eevee", "preview")), default=engines.AUTO,
                   help="the engine compared with the reference (default auto: Cycles where this "
                        "Blender renders volume grids, else EEVEE)")
    i = sub.add_parser("import", help="import a CT (and PET, MR) study into a .blend with its VDB cache")
    i.add_argument("--folder", help="a DICOM folder holding the study: its CT, PET and MR (the series with the "
                                    "most slices of each) and the RTSTRUCT/SEG drawn on them (instead of --ct)")
    for m in IMAGES:   # one set of flags per image modality; the CT is required, the rest join in its frame
        i.add_argument(f"--{m.key}", help=f"{m.label}: DICOM folder or file, NIfTI (.nii/.nii.gz), NRRD "
                                          "(.nrrd/.nhdr) or TIFF stack")
        i.add_argument(f"--{m.key}-series", help=f"id (or its start) of the {m.label} series to take, as --list shows")
        i.add_argument(f"--{m.key}-spacing", nargs=3, type=float, metavar=("X", "Y", "Z"),
                       help=f"voxel spacing in mm of a {m.label} TIFF stack (TIFF carries none)")
    i.add_argument("--out", help="the .blend to write (the .vdb goes beside it)")
    i.add_argument("--list", action="store_true", help="list the series found at --folder or each image's path "
                                                       "and stop")
    i.add_argument("--allow-outside-data", action="store_true",
                   help="read a detached NRRD's data from outside its header's folder (refused by default)")
    i.add_argument("--seg", action="append", default=[], metavar="PATH",
                   help="a segmentation to add: RTSTRUCT, DICOM SEG, NIfTI or NRRD label map (repeatable)")
    i.add_argument("--fuse-anyway", action="store_true",
                   help="fuse a PET or MR whose FrameOfReferenceUID or patient differs from the CT's, as their "
                        "headers place them (refused by default; the study then carries a warning)")
    g = sub.add_parser("segment", help="add segmentations (RTSTRUCT, SEG, label maps) to a study as masks and surfaces")
    g.add_argument("blend", help="the study .blend")
    g.add_argument("--add", action="append", default=[], metavar="PATH",
                   help="RTSTRUCT or SEG file, NIfTI/NRRD label map (repeatable)")
    g.add_argument("--sphere", nargs=4, type=float, action="append", default=[], metavar=("X", "Y", "Z", "R"),
                   help="a spherical VOI: centre in patient mm (DICOM LPS) and radius in mm (repeatable)")
    g.add_argument("--box", nargs=6, type=float, action="append", default=[],
                   metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="a box VOI between two corners in patient mm (repeatable)")
    g.add_argument("--allow-outside-data", action="store_true",
                   help="read a detached NRRD's data from outside its header's folder")
    g.add_argument("--out", help="the study .blend with the segments (default: overwrite the input)")
    t = sub.add_parser("stats", help="VOI measurements per segment: SUVmax/mean/peak, MTV, TLG, HU, volume")
    t.add_argument("blend", help="the study .blend")
    t.add_argument("--segment", action="append", metavar="NAME", help="measure only this segment (repeatable)")
    t.add_argument("--mtv-suv", type=float, help="MTV threshold in SUV (default: the study's, 2.5)")
    t.add_argument("--mtv-percent", type=float, help="MTV threshold in percent of SUVmax (default: the study's, 41)")
    t.add_argument("--out", help="write the records to this .json or .csv as well")
    o = sub.add_parser("probe", help="HU and SUV under one pixel of the camera's image (first visible, SUV max)")
    o.add_argument("blend", help="the study .blend")
    o.add_argument("--pixel", nargs=2, type=int, required=True, metavar=("X", "Y"),
                   help="the pixel, from the image's top left")
    _size(o)
    r = sub.add_parser("render", help="render a study .blend from its scene camera")
    r.add_argument("blend", help="the study .blend")
    r.add_argument("--out", required=True, help="image to write: .png, .npy (linear floats) or .dcm (a DICOM "
                                                "Secondary Capture, without patient data unless --keep-patient)")
    r.add_argument("--keep-patient", metavar="DIR",
                   help="a .dcm output carries the patient and study attributes of the study's source series "
                        "in DIR (checked: a folder of another study is refused), so that a PACS files it with "
                        "the study; the file then holds patient data")
    r.add_argument("--engine", choices=engines.choices(), default=engines.AUTO,
                   help="default auto: Cycles where this Blender renders volume grids, else EEVEE")
    r.add_argument("--quality", choices=("interactive", "full"), default="full",
                   help="preview quality (engine preview only; default full)")
    _size(r)
    r.add_argument("--samples", type=int, help="Cycles/EEVEE samples")
    _look(r, MODALITY_KEYS, tuple(PROJECTIONS), "for this render (the study keeps its own)")
    r.add_argument("--view", choices=("camera", *VIEWS), default="camera",
                   help="camera: the scene's (default); or an orthographic view framing the study, radiological: "
                        "in the anterior view the patient's right is on the image's left and superior at the top "
                        "(posterior: seen from behind; left, right: from that side of the patient; superior: from "
                        "above the head; inferior: from the feet, the axial convention)")
    r.add_argument("--fit", choices=MODALITY_KEYS, metavar="MOD",
                   help="with --view: frame that modality's voxel centres exactly, one pixel per voxel, each "
                        "pixel's ray through a voxel-centre column (the size is the grid's: no --size)")
    r.add_argument("--slab", type=float, metavar="MM",
                   help="keep only a slab MM thick across the view (a thin MIP slab, a fused thin slice), for this "
                        "render; the view must look along the study's axes (a named --view)")
    r.add_argument("--slab-centre", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="the slab's middle in patient mm (DICOM LPS); default the study's centre")
    r.add_argument("--pixels", choices=PIXELS, default="point",
                   help="point: the ray through each pixel's centre (default); area: the mean over "
                        "the pixel (anti-aliased edges; Cycles' one-pixel box, the others 4x4 rays)")
    c = sub.add_parser("classify", help="LH-classify a study: FL/FH grids, LH histogram image, proposed 2D TF")
    c.add_argument("blend", help="the study .blend")
    c.add_argument("--method", choices=tuple(LH_METHODS), default="region",
                   help="inner/boundary criterion: region space (paper eq. 3-5) or gradient threshold")
    c.add_argument("--modality", choices=MODALITY_KEYS, default="ct")
    c.add_argument("--depth-groups", type=int, default=1, help="LH histograms grouped by depth (default 1)")
    c.add_argument("--device", choices=("auto", "gpu", "cpu"), default="auto",
                   help="where the tracks run: the GPU's compute shaders (auto: when this Blender has "
                        "them) or numpy on the CPU, the reference")
    c.add_argument("--out", help="the classified study .blend (default: overwrite the input)")
    n = sub.add_parser("denoise", help="add a denoised grid <modality>_denoised (the original is kept)")
    n.add_argument("blend", help="the study .blend")
    n.add_argument("--method", choices=("mlp", "diffusion", "nlm", "tv", "bilateral", "wavelet", "gaussian"),
                   default="mlp")
    n.add_argument("--modality", choices=MODALITY_KEYS, default="ct")
    n.add_argument("--noise-sd", type=float, help="noise sd in the modality's units (default: estimated)")
    n.add_argument("--out", help="the study .blend with the denoised grid (default: overwrite the input)")
    a = sub.add_parser("animate", help="render an animation: PNG frames and an MP4 (resumes an interrupted run)")
    a.add_argument("blend", help="the study .blend")
    a.add_argument("--kind", choices=tuple(ANIMATION_KINDS), required=True,
                   help="mip-cine: the rotating MIP of the PET in inverse grey; turntable with --projection: "
                        "the same orbit with the study's look")
    a.add_argument("--frames", type=int, required=True, help="number of frames")
    a.add_argument("--out", required=True, help="folder for frame_0001.png ... and <kind>.mp4")
    a.add_argument("--engine", choices=engines.choices(), default="preview")
    _size(a)
    a.add_argument("--samples", type=int, help="Cycles/EEVEE samples")
    a.add_argument("--from", dest="start", type=float, help="tf-sweep: first spike centre (default: window low)")
    a.add_argument("--to", dest="end", type=float, help="tf-sweep: last spike centre (default: window high)")
    a.add_argument("--modality", choices=MODALITY_KEYS, default="ct", help="tf-sweep: whose spike moves")
    a.add_argument("--axis", choices=("x", "y", "z"), default="y", help="clip: the axis flown along")
    _look(a, MODALITY_KEYS, tuple(PROJECTIONS), "for this animation (the study keeps its own)")
    a.add_argument("--fps", type=int, default=24)
    a.add_argument("--no-mp4", action="store_true", help="PNG frames only")
    lk = sub.add_parser("look", help="write a look into a study: presets, LUTs, windows, fusion, projection, view")
    lk.add_argument("blend", help="the study .blend")
    _look(lk, MODALITY_KEYS, tuple(PROJECTIONS), "written into the study")
    lk.add_argument("--view", choices=("camera", *VIEWS), help="set the scene camera to a named orthographic view")
    lk.add_argument("--out", help="the .blend to write (default: the input; another name gets its own VDB copy)")
    b = sub.add_parser("batch", help="a cohort on Dask: import, stills, animations per manifest row (resumable)")
    b.add_argument("manifest", help="CSV or JSON: id, ct, pet[, mr, preset, outputs, size] per study")
    b.add_argument("--out", required=True, help="folder for <id>/... outputs and summary.csv/json")
    b.add_argument("--scheduler", help="address of a running Dask scheduler (default: a local cluster)")
    b.add_argument("--workers", type=int, default=2, help="local cluster workers (default 2)")
    b.add_argument("--retries", type=int, default=2, help="retries of a failed task (default 2)")
    return p


# Bounds of the flags: checked before any work (a size of 10^6 or a NaN centre is a typo).
FLAG_BOUNDS = {"size": (1, 16384), "samples": (1, 65536), "frames": (1, 100000), "fps": (1, 240),
               "depth_groups": (1, 64), "ct_spacing": (1e-3, 1000.0), "pet_spacing": (1e-3, 1000.0),
               "mr_spacing": (1e-3, 1000.0),
               "noise_sd": (1e-9, 1e9), "start": (-1e9, 1e9), "end": (-1e9, 1e9),
               "workers": (1, 256), "retries": (0, 100), "mtv_suv": (0.0, 1e6), "mtv_percent": (0.0, 100.0),
               "sphere": (-1e5, 1e5), "box": (-1e5, 1e5)}


def _check_flags(args):
    """Every numeric flag finite and within FLAG_BOUNDS (names as on the command line)."""
    import math
    for name, (lo, hi) in FLAG_BOUNDS.items():
        value = getattr(args, name, None)
        if value is None:
            continue
        values = value if isinstance(value, (list, tuple)) else [value]
        values = [x for v in values for x in (v if isinstance(v, (list, tuple)) else [v])]   # --sphere, --box
        for v in values:
            if not (math.isfinite(v) and lo <= v <= hi):
                flag = "--" + {"start": "from", "end": "to"}.get(name, name).replace("_", "-")
                raise _UsageError(f"{PROG}: {flag} must be between {lo:g} and {hi:g}, got {v:g}")


def run(args) -> dict:
    from . import commands
    from .core.modality import KEYS as MODALITY_KEYS
    if args.command == "demo":
        size = tuple(args.size) if args.size else (256, 256)
        sp = args.ct_spacing
        return commands.demo(args.out, size, args.samples, (sp, sp, sp),
                             log=_stderr_line, engine=args.engine)
    if args.command == "import":
        if bool(args.folder) == bool(args.ct):
            raise _UsageError(f"{PROG} import: give --folder DIR, or --ct PATH (with --pet, --mr)")
        if args.list:
            from .core import loaders
            paths = {"folder": args.folder, **{key: getattr(args, key) for key in MODALITY_KEYS}}
            return {name: loaders.list_series(path) for name, path in paths.items()
                    if path and not path.lower().endswith((".nii", ".nii.gz", ".nrrd", ".nhdr"))}
        if not args.out:
            raise _UsageError(f"{PROG} import: --out is required (or --list)")
        if args.folder:
            return commands.import_folder(args.folder, args.out, log=_stderr_line,
                                          allow_outside_data=args.allow_outside_data, fuse_anyway=args.fuse_anyway)
        sources = {key: commands.Source(getattr(args, key), getattr(args, f"{key}_series"),
                                        getattr(args, f"{key}_spacing"))
                   for key in MODALITY_KEYS if getattr(args, key)}
        return commands.import_sources(sources, args.out, log=_stderr_line, allow_outside_data=args.allow_outside_data,
                                       seg_paths=args.seg, fuse_anyway=args.fuse_anyway)
    if args.command == "segment":
        if not (args.add or args.sphere or args.box):
            raise _UsageError(f"{PROG} segment: give --add PATH, --sphere X Y Z R or --box X0 Y0 Z0 X1 Y1 Z1")
        shapes = [("sphere", v) for v in args.sphere] + [("box", v) for v in args.box]
        return commands.segment_study(args.blend, args.add, args.out, args.allow_outside_data, log=_stderr_line,
                                      shapes=shapes)
    if args.command == "stats":
        return commands.stats_file(args.blend, args.out, args.segment, args.mtv_suv, args.mtv_percent)
    if args.command == "probe":
        return commands.probe_file(args.blend, args.pixel[0], args.pixel[1], tuple(args.size) if args.size else None)
    if args.command == "classify":
        return commands.classify_study(args.blend, args.out, args.method, args.modality, args.depth_groups,
                                       device=args.device)
    if args.command == "denoise":
        return commands.denoise_study(args.blend, args.out, args.method, args.modality, args.noise_sd)
    if args.command == "animate":
        from .commands import animate
        return animate.animate_file(args.blend, args.kind, args.frames, args.out, args.engine, args.size,
                                    args.samples, args.start, args.end, args.modality, args.axis, args.fps,
                                    not args.no_mp4, progress=_stderr_progress("animate"), look=_look_of(args))
    if args.command == "batch":
        from . import batch
        return batch.run_batch(args.manifest, args.out, args.scheduler, args.workers, args.retries,
                               progress=_stderr_line)
    if args.command == "render":
        return commands.render_file(args.blend, args.out, args.engine, args.size, args.samples,
                                    args.quality, args.pixels, log=_stderr_line, view=args.view, fit=args.fit,
                                    look=_look_of(args), slab_mm=args.slab, slab_centre_mm=args.slab_centre,
                                    keep_patient=args.keep_patient)
    if args.command == "look":
        from .commands import look
        return look.look_file(args.blend, _look_of(args), args.out)
    raise _UsageError(f"{PROG}: unknown command {args.command}")


def _stderr_line(message):
    """One line on standard error, control characters escaped (a name cannot forge a line)."""
    from .core.limits import printable
    print(printable(message, limit=2000), file=sys.stderr, flush=True)


def _stderr_progress(label):
    def report(fraction):
        print(f"{PROG} {label}: {100 * fraction:.0f}%", file=sys.stderr, flush=True)
    return report


@contextlib.contextmanager
def stdout_to_stderr():
    """Standard output carries only the JSON record: whatever Blender and the libraries print
    meanwhile (render progress, GPU and logging lines) goes to standard error."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        os.dup2(2, 1)
    except OSError:       # no file descriptors (an embedded interpreter): leave as it is
        yield
        return
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    code, result = _main(argv)
    if result is not None:
        from .core.safe_write import json_text
        print(json_text(result), flush=True)
    return code


def _main(argv) -> tuple[int, dict | None]:
    try:
        args = build_parser().parse_args(argv)   # --help and usage go to their usual streams
        _check_flags(args)
        with stdout_to_stderr():
            result = run(args)
    except SystemExit as e:  # --help
        return int(e.code or 0), None
    except _UsageError as e:
        _stderr_line(str(e))
        return 2, None
    except Exception as e:  # noqa: BLE001 - one clear line, not a traceback
        if os.environ.get("PETCT_DEBUG"):
            raise
        from .core.errors import InputError
        kind = "error" if isinstance(e, (InputError, OSError)) else f"internal error ({type(e).__name__})"
        _stderr_line(f"{PROG}: {kind}: {e}")
        return 1, None
    return 0, result


def blender_cli_command(argv) -> int:
    """Handler of ``blender -b -c petct ...`` (registered with bpy.utils.register_cli_command)."""
    return main(argv)
