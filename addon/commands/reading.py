"""Read a study: segmentations added, VOI measurements written, the value probe."""
from __future__ import annotations

import os

import bpy

from ..host import bundled
from ..scene import study
from ..core import locks
from ..core.errors import InputError
from .importing import open_blend
from .outputs import check_study_outputs, study_inputs
from ..scene import segmentation
from ..core import safe_write
from ..core import segments as core_segments


def segment_study(blend: str, add_paths, out_blend: str | None = None, allow_outside_data: bool = False,
                  log=print, shapes=()) -> dict:
    """_segment_study under the study's lock: one writer per study (core/locks)."""
    with locks.study_lock(out_blend or blend):
        return _segment_study(blend=blend, add_paths=add_paths, out_blend=out_blend, allow_outside_data=allow_outside_data, log=log, shapes=shapes)


def _segment_study(blend: str, add_paths, out_blend: str | None = None, allow_outside_data: bool = False,
                  log=print, shapes=()) -> dict:
    """Add the segmentations at add_paths (RTSTRUCT, SEG, NIfTI/NRRD label maps) and the
    placed VOIs in `shapes` (("sphere", (x, y, z, r)) or ("box", (x0, y0, z0, x1, y1, z1)),
    patient mm) to the study in `blend`, saved as out_blend (default: in place); see
    segmentation.add_segments."""
    bundled.ensure_bundled_modules("openvdb")
    scene = open_blend(blend)
    obj = study.find_study(scene)
    in_place = out_blend is None or safe_write.same_file(out_blend, blend)
    inputs = [os.path.abspath(blend), *study_inputs(obj), *map(os.path.abspath, add_paths)]
    out_blend, vdb_out = check_study_outputs(out_blend or blend, inputs, in_place)
    segs, notes = segmentation.read_segments(obj, "ct", allow_outside_data, add_paths)
    taken = {item.name for item in obj.petct.segments} | {s.name for s in segs}
    for kind, values in shapes:        # "sphere 1", "sphere 2", ...: never a name in use
        name = core_segments.placed_name(kind, taken)
        taken.add(name)
        segs.append(segmentation.placed_voi(obj, kind, values, name))
    for line in notes:
        log(line)
    names = segmentation.add_segments(obj, segs, vdb_out)
    study.save_blend(out_blend)
    return {"blend": out_blend, "vdb": vdb_out,
            "segments": [{"name": s.name, "grid": n, "source": s.source, "voxels": s.voxels,
                          "volume_ml": round(s.volume_ml, 3)} for s, n in zip(segs, names)]}


STATS_SUFFIXES = (".json", ".csv")


def stats_file(blend: str, out: str | None = None, names=None, mtv_suv: float | None = None,
               mtv_percent: float | None = None) -> dict:
    """VOI measurements of the study's segments (core/voi.py), written to out (.json: the
    records; .csv: one row per segment) when given, and returned."""
    if out:
        safe_write.check_output(out, STATS_SUFFIXES, [blend])
    scene = open_blend(blend)
    obj = study.find_study(scene)
    if not len(obj.petct.segments):
        raise InputError("the study has no segments: add some with `segment FILE.blend --add PATH`")
    if mtv_suv is not None:
        obj.petct.mtv_suv = mtv_suv
    if mtv_percent is not None:
        obj.petct.mtv_percent = mtv_percent
    records = segmentation.measure(obj, names)
    if out:
        write_stats(records, out)
    return {"blend": os.path.abspath(blend), "segments": records, **({"out": os.path.abspath(out)} if out else {})}


def write_stats(records: list[dict], path: str):
    """The records as JSON or CSV (by the suffix), verified and renamed into place."""
    import csv
    import io

    if path.lower().endswith(".json"):
        safe_write.write_json(path, {"segments": records})
        return
    columns = list(dict.fromkeys(k for r in records for k in r))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    for r in records:
        writer.writerow({k: safe_write.csv_cell(" ".join(map(str, v)) if isinstance(v, list) else v) for k, v in r.items()})
    safe_write.write_bytes(path, buffer.getvalue().encode("utf-8"), "CSV")


def probe_file(blend: str, x: int, y: int, size=None) -> dict:
    """HU and SUV under pixel (x, y) (from the top left) of the study's camera image at
    `size` (default: the scene's resolution); see core/probe.py."""
    scene = open_blend(blend)
    obj = study.find_study(scene)
    bpy.context.view_layer.update()
    camera = study.camera_model(scene, size=size)
    record = segmentation.ProbeScene(obj).pixel(camera, int(x), int(y))
    return {"blend": os.path.abspath(blend), "pixel": [int(x), int(y)], "size": [camera.width, camera.height],
            **record}
