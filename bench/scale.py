"""Whole-body scale: the cost of every stage as the volume grows.

A torso phantom (core/phantom.torso_phantom: body, lungs, liver, kidneys, aorta, spine,
lesions, CT noise 15 HU; its PET at 4 mm) is written as DICOM series at each size; then every
stage runs in a fresh process, which reports its seconds and its peak resident memory
(VmHWM) beside an idle worker's (the same imports, no work):

- import: our DICOM reader, and SimpleITK's ImageSeriesReader on the same files (the baseline);
- study: the whole `import` command (CT and PET read, VDB written, .blend saved);
- vdb_write: the study's grids written to one VDB;
- preview: texture upload and one interactive and one full-quality frame at 500x500 offscreen;
  eevee: one EEVEE frame (1 sample) of the same study at the same size;
- lh: LH classification as `classify` runs it (tracks on the GPU), proposal and histogram;
  lh_numpy: the same with the numpy tracker (the reference), up to LH_NUMPY_MAX_VOXELS;
- denoise_mlp, denoise_diffusion: up to DENOISE_MAX_VOXELS.

Per stage, the fitted exponent of time and of memory against voxels (log-log least squares)
is a record of its own, and docs/scale.png plots them all. Sizes: PETCT_SCALE_SIZES (default
"128x128x128 256x256x256 512x512x300 512x512x600"; add 512x512x1200 for the full curve);
PETCT_SCALE_STAGES names the stages to run (default: all).
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))

DEFAULT_SIZES = "128x128x128 256x256x256 512x512x300 512x512x600"
LH_NUMPY_MAX_VOXELS = 20_000_000
DENOISE_MAX_VOXELS = 80_000_000
PREVIEW_SIZE = (500, 500)
STAGES = ("import", "import_simpleitk", "study", "vdb_write", "preview", "eevee", "lh", "lh_numpy",
          "denoise_mlp", "denoise_diffusion")
NEEDS_BPY = {"study", "vdb_write", "preview", "eevee", "lh", "lh_numpy"}


def _vm_hwm_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _volume(folder):
    """The CT as the import gives it: air below CT's empty-space threshold (so the VDB write
    is sparse, as the study's is)."""
    from petct_fusion.addon.core.grid import DEFAULT_BACKGROUND, DEFAULT_EMPTY_BELOW, Grid
    meta = json.load(open(os.path.join(folder, "ct.json")))
    return Grid(np.load(os.path.join(folder, "ct.npy"), mmap_mode=None), np.array(meta["affine"]), "ct", "HU",
                DEFAULT_BACKGROUND["ct"], DEFAULT_EMPTY_BELOW["ct"])


def _stage_import(folder):
    import pydicom  # noqa: F401 - imported before the clock, as SimpleITK is for its stage
    from petct_fusion.addon.core import loaders
    t = time.perf_counter()
    grid, _ = loaders.load_volume(os.path.join(folder, "dicom", "ct"), "ct")
    return time.perf_counter() - t, {"shape": list(grid.shape)}


def _stage_import_simpleitk(folder):
    import SimpleITK as sitk
    t = time.perf_counter()
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(os.path.join(folder, "dicom", "ct")))
    image = reader.Execute()
    arr = sitk.GetArrayViewFromImage(image)
    return time.perf_counter() - t, {"shape": list(arr.shape[::-1])}


def _stage_study(folder):
    from petct_fusion.addon import commands
    out = os.path.join(folder, "study", "study.blend")
    shutil.rmtree(os.path.dirname(out), ignore_errors=True)
    t = time.perf_counter()
    commands.import_study(os.path.join(folder, "dicom", "ct"), os.path.join(folder, "dicom", "pet"), out,
                          log=lambda m: None)
    return time.perf_counter() - t, {}


def _stage_vdb_write(folder):
    from petct_fusion.addon.core import vdb
    grid = _volume(folder)
    path = os.path.join(folder, "write_test.vdb")
    t = time.perf_counter()
    counts = vdb.write_vdb(path, [grid])
    seconds = time.perf_counter() - t
    size_mb = os.path.getsize(path) / 2 ** 20
    os.remove(path)
    return seconds, {"file_mb": round(size_mb, 1), "active_voxels": int(sum(counts.values()))}


def _stage_preview(folder):
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(os.path.join(folder, "study", "study.blend"))
    obj = study.find_study(scene)
    t = time.perf_counter()
    textures = preview.study_textures(obj, obj.petct.preview_bits)
    upload = time.perf_counter() - t
    params = obj.petct.to_params()
    view = preview.View.from_camera(study.camera_model(scene, size=PREVIEW_SIZE))
    target = preview.Target(*PREVIEW_SIZE)
    frames = {}
    for q in ("interactive", "full"):
        target.draw(textures, params, view, q)   # warm-up: shader compile, first binds
        target.sync()
        t = time.perf_counter()
        target.draw(textures, params, view, q)
        target.sync()
        frames[q] = time.perf_counter() - t
    target.free()
    return upload + frames["full"], {"upload_seconds": round(upload, 3),
                                     "interactive_frame_seconds": round(frames["interactive"], 4),
                                     "full_frame_seconds": round(frames["full"], 4),
                                     "texture_mb": round(textures.texture_bytes / 2 ** 20, 1)}


def _stage_eevee(folder):
    from petct_fusion.addon import commands
    scene = commands.open_blend(os.path.join(folder, "study", "study.blend"))
    image, seconds = commands.render_image(scene, "eevee", PREVIEW_SIZE, 1)
    return seconds, {"max_pixel": round(float(image.max()), 3)}


def _lh(folder, device):
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import lh_gpu
    grid = _volume(folder)
    tracker, _ = lh_gpu.tracker(device)
    t = time.perf_counter()
    result, regions, _ = commands.classify_grids(grid, "region", 1, None, tracker)
    return time.perf_counter() - t, {"tracked_on": result.tracked_on,
                                     "boundary_fraction": round(float(result.boundary.mean()), 4),
                                     "regions": len(regions)}


def _denoise(folder, method):
    from petct_fusion.addon.core import denoise
    grid = _volume(folder)
    t = time.perf_counter()
    denoise.denoise(grid.values, grid.spacing_mm, denoise.DenoiseSettings(method=method))
    return time.perf_counter() - t, {}


def worker(stage: str, folder: str):
    if stage in NEEDS_BPY or stage == "idle_bpy":
        import bpy  # noqa: F401
        import petct_fusion
        from petct_fusion.addon.host.bundled import ensure_bundled_modules
        petct_fusion.register()
        ensure_bundled_modules()
    if stage.startswith("idle"):
        seconds, extra = 0.0, {}
    elif stage in ("lh", "lh_numpy"):
        seconds, extra = _lh(folder, "gpu" if stage == "lh" else "cpu")
    elif stage.startswith("denoise_"):
        seconds, extra = _denoise(folder, stage.split("_", 1)[1])
    else:
        seconds, extra = globals()[f"_stage_{stage}"](folder)
    print(json.dumps({"seconds": seconds, "peak_mb": _vm_hwm_mb(), **extra}))


def run_worker(stage, folder):
    proc = subprocess.run([sys.executable, __file__, "--worker", stage, folder], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": os.path.dirname(ROOT)})
    lines = [l for l in proc.stdout.splitlines() if l.startswith("{")]
    if proc.returncode or not lines:
        raise RuntimeError(f"stage {stage} failed: {proc.stderr[-1500:]}")
    return json.loads(lines[-1])


def write_case(shape, folder):
    """The phantom's CT and PET as DICOM series, and the CT as .npy for the stages that
    start from a volume in memory."""
    from petct_fusion.addon.core import dicom_write, phantom
    ct = phantom.torso_phantom(shape)
    pet = phantom.torso_pet(shape)
    info = dicom_write.StudyInfo.new()
    dicom_write.write_ct_series(ct, os.path.join(folder, "dicom", "ct"), info)
    dicom_write.write_pet_series(pet, os.path.join(folder, "dicom", "pet"), info)
    np.save(os.path.join(folder, "ct.npy"), ct.values)
    json.dump({"affine": ct.affine.tolist()}, open(os.path.join(folder, "ct.json"), "w"))
    return ct, pet


def fit_exponent(voxels, values):
    """Slope of log(value) against log(voxels): 1 is linear."""
    x, y = np.log(np.asarray(voxels, float)), np.log(np.maximum(np.asarray(values, float), 1e-9))
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else float("nan")


def plot(records, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for stage in STAGES:
        rs = [r for r in records if r.get("stage") == stage]
        if len(rs) < 2:
            continue
        v = [r["voxels"] for r in rs]
        a.loglog(v, [r["seconds"] for r in rs], "o-", label=stage)
        b.loglog(v, [r["peak_mb_over_idle"] / r["volume_mb"] for r in rs], "o-", label=stage)
    a.set_xlabel("CT voxels")
    a.set_ylabel("seconds")
    a.set_title("time per stage")
    b.set_xlabel("CT voxels")
    b.set_ylabel("peak memory over idle / float32 CT")
    b.set_title("memory per stage")
    a.grid(True, which="both", alpha=0.3)
    b.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    from petct_fusion.addon.core.records import emit
    sizes = [tuple(int(n) for n in s.split("x")) for s in os.environ.get("PETCT_SCALE_SIZES", DEFAULT_SIZES).split()]
    idle = {"python": run_worker("idle", "-")["peak_mb"], "bpy": run_worker("idle_bpy", "-")["peak_mb"]}
    records = []
    for shape in sizes:
        voxels = int(np.prod(shape))
        with tempfile.TemporaryDirectory(dir=os.environ.get("PETCT_SCALE_TMP")) as folder:
            t = time.perf_counter()
            ct, pet = write_case(shape, folder)
            setup = time.perf_counter() - t
            volume_mb = ct.values.nbytes / 2 ** 20
            del ct
            for stage in os.environ.get("PETCT_SCALE_STAGES", " ".join(STAGES)).split():
                if stage == "lh_numpy" and voxels > LH_NUMPY_MAX_VOXELS:
                    continue
                if stage.startswith("denoise") and voxels > DENOISE_MAX_VOXELS:
                    continue
                r = run_worker(stage, folder)
                base = idle["bpy"] if stage in NEEDS_BPY else idle["python"]
                rec = {"bench": "scale", "case": f"{stage} {'x'.join(map(str, shape))}", "stage": stage,
                       "shape": list(shape), "voxels": voxels, "volume_mb": round(volume_mb, 1),
                       "pet_shape": list(pet.shape), "setup_seconds": round(setup, 1),
                       "seconds": round(r.pop("seconds"), 3), "peak_mb": round(r["peak_mb"], 1),
                       "idle_worker_mb": round(base, 1),
                       "peak_mb_over_idle": round(r.pop("peak_mb") - base, 1), **r}
                rec["memory_ratio"] = round(rec["peak_mb_over_idle"] / volume_mb, 2)
                if stage == "import_simpleitk" and any(x["stage"] == "import" for x in records):
                    ours = next(x for x in records if x["stage"] == "import" and x["shape"] == list(shape))
                    ours["simpleitk_seconds"] = rec["seconds"]
                    ours["time_ratio_vs_simpleitk"] = round(ours["seconds"] / rec["seconds"], 3)
                    rec["time_ratio_vs_simpleitk"] = round(ours["seconds"] / rec["seconds"], 3)
                if stage == "lh_numpy" and any(x["stage"] == "lh" for x in records):
                    gpu = next(x for x in records if x["stage"] == "lh" and x["shape"] == list(shape))
                    rec["gpu_speedup"] = round(rec["seconds"] / gpu["seconds"], 2)
                records.append(rec)
                emit(rec)
    for stage in STAGES:
        rs = [r for r in records if r["stage"] == stage]
        if len(rs) >= 2:
            emit({"bench": "scale", "case": f"{stage} exponent", "stage": stage, "sizes": [r["shape"] for r in rs],
                  "time_exponent": round(fit_exponent([r["voxels"] for r in rs], [r["seconds"] for r in rs]), 3),
                  "memory_exponent": round(fit_exponent([r["voxels"] for r in rs],
                                                        [max(r["peak_mb_over_idle"], 1.0) for r in rs]), 3)})
    if "PETCT_SCALE_STAGES" not in os.environ:   # the README's plot shows every stage
        out = os.path.join(ROOT, "docs", "scale.png")
        plot(records, out)
        print(f"bench scale: plot {os.path.relpath(out, ROOT)}", file=sys.stderr)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        worker(sys.argv[2], sys.argv[3])
    else:
        main()
