"""Cohorts on Dask: `batch MANIFEST --out DIR [--scheduler ADDRESS] [--workers N] [--retries K]`.

Each manifest row (CSV or JSON: id, ct, pet, optional mr, preset and outputs) becomes Dask tasks
that run in worker processes with the project's environment (a Python with the bpy
module): import the study (or reuse it), render its stills, and render an animation whose
frames are split into chunks across the workers (the per-frame resume of `animate` is the
unit of work), then encode the MP4 once all frames exist. Without --scheduler a
LocalCluster starts on this machine; with it, the tasks go to a running cluster.

Everything a task writes is verified and renamed into place (core/safe_write), with a record
beside it (`<output>.batch.json`) holding the key of what produced it (the row and the output
settings): a rerun skips outputs whose record matches, so a killed batch continues and a
changed row reruns only that study. A task that fails is retried up to K times (a killed
worker's tasks are rescheduled by Dask); a bad study fails alone. The report
(DIR/summary.csv and DIR/summary.json) lists every study as done, failed (one line) or
skipped.

The tasks import bpy in the worker; the client (this process) needs only dask.
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import os
import re
import sys
import time

from .core import safe_write
from .core.errors import InputError
from .core.limits import printable
from .core.animation import KINDS as animation_kinds
from .core.modality import KEYS
from .core.engines import choices as engine_choices

DEFAULT_OUTPUTS = "still:preview"
# The measurements the summary carries per segment (stats.csv has them all).
SUMMARY_STATS = ("segment", "volume_ml", "suv_max", "suv_peak", "suv_mean", "mtv_abs_ml", "tlg_abs")
ANIMATION_KINDS = tuple(animation_kinds)
DEFAULT_SIZE = (256, 256)
FRAMES_PER_CHUNK = 4
RECORD_SUFFIX = ".batch.json"


# ------------------------------------------------------------------ manifest (no bpy)

def read_manifest(path: str) -> list[dict]:
    """The rows of a CSV or JSON manifest, checked: a unique, file-safe id and a CT path
    each; relative paths are taken from the manifest's folder."""
    if not os.path.isfile(path):
        raise InputError(f"no such manifest: {printable(path)}")
    with open(path, newline="") as f:
        if path.lower().endswith(".json"):
            try:
                rows = json.load(f)
            except ValueError as e:
                raise InputError(f"manifest {printable(path)} is not JSON: {e}") from None
            rows = rows.get("studies", rows) if isinstance(rows, dict) else rows
        else:
            rows = list(csv.DictReader(f))
    if not isinstance(rows, list) or not rows:
        raise InputError(f"manifest {printable(path)} holds no studies")
    folder = os.path.dirname(os.path.abspath(path))
    seen, out = set(), []
    for n, row in enumerate(rows, 1):
        row = {str(k).strip(): ("" if v is None else str(v).strip()) for k, v in dict(row).items()}
        sid = row.get("id", "")
        if not sid or not all(c.isalnum() or c in "-_." for c in sid) or sid.startswith("."):
            raise InputError(f"manifest row {n}: id {printable(sid)!r} must be letters, digits, - _ . only")
        if sid in seen:
            raise InputError(f"manifest row {n}: id {sid} appears twice")
        seen.add(sid)
        if not row.get("ct"):
            raise InputError(f"manifest row {n} ({sid}): no ct path")
        for key in KEYS:
            if row.get(key) and not os.path.isabs(row[key]):
                row[key] = os.path.normpath(os.path.join(folder, row[key]))
        row["segmentation"] = ";".join(p if os.path.isabs(p) else os.path.normpath(os.path.join(folder, p))
                                       for p in seg_paths(row))
        row["outputs"] = row.get("outputs") or DEFAULT_OUTPUTS
        if any(k == "stats" for k, _e, _n in parse_outputs(row["outputs"], sid)) and not row["segmentation"]:
            raise InputError(f"manifest row {n} ({sid}): output stats needs a segmentation column")
        out.append(row)
    return out


def seg_paths(row: dict) -> list[str]:
    """The row's segmentation files (column `segmentation`, ';'-separated)."""
    return [p.strip() for p in row.get("segmentation", "").split(";") if p.strip()]


def parse_outputs(spec: str, sid: str = "") -> list[tuple[str, str, int]]:
    """'still:preview;still:eevee;turntable:12;stats' -> [('still', 'preview', 0), ...,
    ('turntable', 'preview', 12), ('stats', '', 0)] (an animation may name its engine:
    'turntable:12:eevee'; stats measures the row's segmentation)."""
    out = []
    for item in [p.strip() for p in spec.replace(",", ";").split(";") if p.strip()]:
        parts = item.split(":")
        if parts == ["stats"]:
            out.append(("stats", "", 0))
        elif parts[0] == "still" and len(parts) == 2 and parts[1] in engine_choices():
            out.append(("still", parts[1], 0))
        elif parts[0] in ANIMATION_KINDS and len(parts) in (2, 3) and parts[1].isdigit() and int(parts[1]) > 0:
            engine = parts[2] if len(parts) == 3 else "preview"
            if engine not in engine_choices():
                raise InputError(f"{sid}: output {item!r}: unknown engine {engine}")
            out.append((parts[0], engine, int(parts[1])))
        else:
            raise InputError(f"{sid}: output {item!r} is not still:<engine>, <kind>:<frames>[:<engine>] or stats")
    return out


def row_key(row: dict) -> str:
    """What the study's import depends on (a changed row reruns its study only)."""
    wanted = {k: row.get(k, "") for k in ("id", "ct", "pet", "preset", "size", "segmentation")}
    if row.get("mr"):   # only when there is one: rows without an MR keep the keys they had
        wanted["mr"] = row["mr"]
    return hashlib.sha256(json.dumps(wanted, sort_keys=True).encode()).hexdigest()[:16]


def output_key(row: dict, *parts) -> str:
    return hashlib.sha256(json.dumps([row_key(row), *parts]).encode()).hexdigest()[:16]


def record_matches(output: str, key: str) -> bool:
    """The output exists and its record says it was made for this key."""
    try:
        with open(output + RECORD_SUFFIX) as f:
            return json.load(f).get("key") == key and os.path.exists(output)
    except (OSError, ValueError):
        return False


def write_record(output: str, key: str, **extra):
    safe_write.write_json(output + RECORD_SUFFIX, {"key": key, **extra}, "batch record")


def _size(row) -> tuple[int, int]:
    if not row.get("size"):
        return DEFAULT_SIZE
    try:
        w, h = (int(v) for v in row["size"].lower().split("x"))
    except ValueError:
        raise InputError(f"{row['id']}: size {row['size']!r} is not WxH") from None
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise InputError(f"{row['id']}: size {row['size']} out of range")
    return w, h


# ------------------------------------------------------------------ tasks (run in workers)

def _blender():
    """bpy with the extension registered, once per worker process."""
    import bpy  # noqa: F401 - starts Blender in this worker
    from . import registration
    from .host.bundled import ensure_bundled_modules
    if not registration.is_registered():
        registration.register()
    ensure_bundled_modules("openvdb")


_opened: dict = {}


def _scene(blend: str):
    """The study's scene in this worker: opened once, reused by the worker's next tasks on
    the same unchanged file (opening a .blend and loading its VDB costs more than a frame)."""
    import bpy
    from . import commands
    stamp = (os.path.abspath(blend), os.stat(blend).st_mtime_ns)
    try:
        valid = _opened.get("stamp") == stamp and _opened["scene"].name == bpy.context.scene.name
    except (KeyError, ReferenceError):   # another file was opened since: the old scene is gone
        valid = False
    if not valid:
        _opened["scene"] = commands.open_blend(blend)
        _opened["stamp"] = stamp
    return _opened["scene"]


def remove_own_temp_files(folder: str):
    """A killed worker may leave a temporary file (never a final name): remove this
    project's own, when nothing else of the study writes there."""
    if os.path.isdir(folder):
        for name in os.listdir(folder):
            if safe_write.is_temp_name(name):
                try:
                    os.remove(os.path.join(folder, name))
                except OSError:
                    pass


def task_import(row: dict, study_dir: str) -> dict:
    """The study's .blend under study_dir (reused when its record matches the row); the
    first task of a study, so leftovers of a killed run are cleared here."""
    remove_own_temp_files(study_dir)
    blend = os.path.join(study_dir, "study.blend")
    key = row_key(row)
    if record_matches(blend, key):
        return {"blend": blend, "skipped": True, "seconds": 0.0}
    t = time.perf_counter()
    _blender()
    from . import commands
    from .scene import study
    _opened.clear()   # the import replaces this worker's scene
    commands.import_study(row["ct"], row.get("pet") or None, blend, log=lambda m: None, seg_paths=seg_paths(row),
                          mr_path=row.get("mr") or None)
    if row.get("preset"):
        from .core import presets
        try:
            modality, style = presets.preset(row["preset"])
        except KeyError as e:
            raise InputError(str(e).strip("'\"")) from None
        obj = study.find_study(commands.open_blend(blend))
        getattr(obj.petct, modality).set_style(style)
        study.save_blend(blend)
    write_record(blend, key)
    return {"blend": blend, "skipped": False, "seconds": round(time.perf_counter() - t, 2)}


def task_still(blend: str, engine: str, size, out_png: str, key: str) -> dict:
    if record_matches(out_png, key):
        return {"still": out_png, "skipped": True, "seconds": 0.0}
    t = time.perf_counter()
    _blender()
    from . import commands
    image, _ = commands.render_image(_scene(blend), engine, tuple(size))
    commands.write_image(image, out_png)
    write_record(out_png, key)
    return {"still": out_png, "skipped": False, "seconds": round(time.perf_counter() - t, 2)}


def task_stats(blend: str, out_csv: str, key: str) -> dict:
    """The study's VOI measurements as stats.csv (and the records, for the summary)."""
    out_json = os.path.splitext(out_csv)[0] + ".json"
    if record_matches(out_csv, key) and os.path.isfile(out_json):
        with open(out_json, encoding="utf-8") as f:
            return {"stats": out_csv, "segments": json.load(f)["segments"], "skipped": True, "seconds": 0.0}
    t = time.perf_counter()
    _blender()
    from . import commands
    _opened.clear()                 # stats_file opens the study itself
    records = commands.stats_file(blend, out_json)["segments"]
    commands.write_stats(records, out_csv)
    write_record(out_csv, key)
    return {"stats": out_csv, "segments": records, "skipped": False, "seconds": round(time.perf_counter() - t, 2)}


def task_plan_animation(blend: str, kind: str, frames: int, out_dir: str, engine: str, size) -> dict:
    """Settings and frames still to render (the folder's own resume record decides)."""
    _blender()
    from .commands import animate
    settings, todo = animate.plan_animation(_scene(blend), kind, frames, out_dir, engine, tuple(size))
    return {"settings": settings, "todo": todo}


def task_frames(blend: str, settings: dict, out_dir: str, indices: list[int]) -> dict:
    t = time.perf_counter()
    _blender()
    from .commands import animate
    from .core import animation
    # A rescheduled chunk (its worker killed) skips frames that are already complete.
    todo = [i for i in indices if not safe_write.is_own_png(os.path.join(out_dir, animation.frame_name(i)))]
    animate.render_frames(_scene(blend), settings, out_dir, todo)
    return {"frames": len(todo), "seconds": round(time.perf_counter() - t, 2)}


def task_encode(out_dir: str, kind: str, frames: int, size, key: str, fps: int = 24) -> dict:
    """The MP4 once every frame exists (no chunk of this animation runs any more)."""
    remove_own_temp_files(out_dir)
    movie = os.path.join(out_dir, f"{kind}.mp4")
    if record_matches(movie, key):
        return {"mp4": movie, "skipped": True}
    _blender()
    from .commands import animate
    from .core import animation
    paths = [os.path.join(out_dir, animation.frame_name(i)) for i in range(1, frames + 1)]
    animate.encode_mp4(paths, movie, fps, tuple(size))
    write_record(movie, key)
    return {"mp4": movie, "skipped": False}


# ------------------------------------------------------------------ the client

BLENDER_SCRIPT_PATH = re.compile(r"[/\\]bpy[/\\]\d+\.\d+[/\\]scripts")


@contextlib.contextmanager
def _worker_sys_path():
    """Local workers are spawned with this process's sys.path; once bpy is loaded it holds
    Blender's script folders, whose inner `bpy` package would shadow the bpy module in a
    fresh worker ("No module named '_bpy'"). They start without those entries."""
    saved = list(sys.path)
    sys.path[:] = [p for p in sys.path if not BLENDER_SCRIPT_PATH.search(p)]
    try:
        yield
    finally:
        sys.path[:] = saved


class _Study:
    def __init__(self, row, out_dir):
        self.row, self.id = row, row["id"]
        self.dir = os.path.join(out_dir, self.id)
        self.pending, self.outputs, self.error, self.seconds = 0, {}, None, 0.0
        self.stats = []
        self.recomputed = False
        self.size = _size(row)


def run_batch(manifest: str, out_dir: str, scheduler: str | None = None, workers: int = 2,
              retries: int = 2, progress=None) -> dict:
    """Run every row of the manifest on Dask; returns the summary (also written as
    DIR/summary.json and DIR/summary.csv)."""
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError("batch needs dask and distributed in this Python (pip install dask distributed)") from None
    rows = read_manifest(manifest)
    out_dir = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    say = progress or (lambda m: print(m, file=sys.stderr, flush=True))
    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="30s")
    else:
        with _worker_sys_path():
            cluster = LocalCluster(n_workers=max(1, int(workers)), threads_per_worker=1, processes=True,
                                   dashboard_address="127.0.0.1:0")
            client = Client(cluster)
        say(f"batch: local Dask cluster, {workers} worker(s); dashboard {client.dashboard_link}")
    t0 = time.perf_counter()
    studies = {r["id"]: _Study(r, out_dir) for r in rows}
    frames_total = sum(n for r in rows for kind, _e, n in parse_outputs(r["outputs"]) if kind != "still")
    counts = {"frames": 0}
    try:
        ac = as_completed()
        jobs = {}

        def submit(study, fn, *args, what):
            fut = client.submit(fn, *args, retries=retries, pure=False)
            jobs[fut.key] = (study, what)
            study.pending += 1
            ac.add(fut)

        for s in studies.values():
            submit(s, task_import, s.row, s.dir, what=("import",))
        done = 0
        for fut in ac:
            s, what = jobs.pop(fut.key)
            s.pending -= 1
            if s.error is not None:
                continue
            try:
                result = fut.result()
            except Exception as e:  # noqa: BLE001 - the study's failure, reported; the rest go on
                s.error = printable(str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__, 300)
                s.pending = 0
            else:
                _next_steps(s, what, result, submit, counts)
            if s.pending == 0:
                done += 1
                say(f"batch: studies {done}/{len(studies)}, frames {counts['frames']}/{frames_total}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary = _summary(studies, time.perf_counter() - t0)
    _write_summary(out_dir, summary)
    return summary


def _next_steps(s: _Study, what, result, submit, counts):
    """What a finished task unlocks: stills and animation plans after the import, frame
    chunks after a plan, the MP4 after the last chunk."""
    step = what[0]
    s.seconds += float(result.get("seconds", 0.0) or 0.0)
    s.recomputed |= not result.get("skipped", True)
    if step == "import":
        s.outputs["blend"] = result["blend"]
        for kind, engine, frames in parse_outputs(s.row["outputs"]):
            if kind == "stats":
                path = os.path.join(s.dir, "stats.csv")
                submit(s, task_stats, result["blend"], path, output_key(s.row, "stats"), what=("stats", path))
            elif kind == "still":
                path = os.path.join(s.dir, f"still_{engine}.png")
                submit(s, task_still, result["blend"], engine, s.size, path,
                       output_key(s.row, "still", engine, list(s.size)), what=("still", engine, path))
            else:
                folder = os.path.join(s.dir, f"{kind}_{engine}")
                submit(s, task_plan_animation, result["blend"], kind, frames, folder, engine, s.size,
                       what=("plan", kind, engine, frames, folder))
    elif step == "still":
        s.outputs[f"still_{what[1]}"] = what[2]
    elif step == "stats":
        s.outputs["stats"] = what[1]
        s.stats = [{k: r.get(k) for k in SUMMARY_STATS if k in r} for r in result["segments"]]
    elif step == "plan":
        _, kind, engine, frames, folder = what
        todo = result["todo"]
        counts["frames"] += frames - len(todo)
        chunks = [todo[i:i + FRAMES_PER_CHUNK] for i in range(0, len(todo), FRAMES_PER_CHUNK)]
        state = {"left": len(chunks), "kind": kind, "frames": frames, "folder": folder, "engine": engine}
        s.outputs[f"{kind}_{engine}"] = folder
        if not chunks:
            _encode(s, state, submit)
        for chunk in chunks:
            submit(s, task_frames, s.outputs["blend"], result["settings"], folder, chunk,
                   what=("frames", state, len(chunk)))
    elif step == "frames":
        state = what[1]
        counts["frames"] += what[2]
        state["left"] -= 1
        if state["left"] == 0:
            _encode(s, state, submit)
    elif step == "encode":
        s.outputs[f"{what[1]}_mp4"] = result["mp4"]


def _encode(s, state, submit):
    key = output_key(s.row, state["kind"], state["engine"], state["frames"], list(s.size))
    submit(s, task_encode, state["folder"], state["kind"], state["frames"], s.size, key,
           what=("encode", f"{state['kind']}_{state['engine']}"))


def _summary(studies, seconds) -> dict:
    rows = []
    for s in studies.values():
        status = "failed" if s.error else ("done" if s.recomputed else "skipped")
        rows.append({"id": s.id, "status": status, "error": s.error or "", "seconds": round(s.seconds, 2),
                     "outputs": s.outputs, **({"stats": s.stats} if s.stats else {})})
    return {"studies": rows, "done": sum(r["status"] == "done" for r in rows),
            "failed": sum(r["status"] == "failed" for r in rows),
            "skipped": sum(r["status"] == "skipped" for r in rows), "seconds": round(seconds, 2)}


def _write_summary(out_dir, summary):
    safe_write.write_json(os.path.join(out_dir, "summary.json"), summary, "batch summary")
    import io
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["id", "status", "error", "seconds", "outputs", "stats"])
    for r in summary["studies"]:
        w.writerow([r["id"], r["status"], r["error"], r["seconds"], json.dumps(r["outputs"], sort_keys=True),
                    json.dumps(r.get("stats", []))])
    safe_write.write_bytes(os.path.join(out_dir, "summary.csv"), buf.getvalue().encode(), "batch summary")

