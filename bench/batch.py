"""Cohort throughput on Dask: studies per minute and frames per second of
`batch` with 1 and 2 local workers, and the one-process loop over the same manifest (the
same task functions called in turn in this process) as the baseline, in the same run.

The cohort: STUDIES copies of the IBSI STS-001 CT (the first 30 slices), each with a
preview still and a 12-frame reference turntable at 96x96 (the reference ray marcher is
CPU-bound work, as Cycles frames are)."""
import glob
import os
import shutil
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from petct_fusion.addon import batch  # noqa: E402
from petct_fusion.addon.core.records import emit  # noqa: E402

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom", "CT", "image")
STUDIES, FRAMES, SLICES = 4, 12, 30
OUTPUTS = f"still:preview;turntable:{FRAMES}:reference"


def make_cohort(folder) -> str:
    files = sorted(glob.glob(os.path.join(SHARED, "*")))[:SLICES]
    lines = ["id,ct,outputs,size"]
    for n in range(STUDIES):
        d = os.path.join(folder, f"s{n}")
        os.makedirs(d)
        for f in files:
            shutil.copy(f, d)
        lines.append(f"s{n},s{n},{OUTPUTS},96x96")
    path = os.path.join(folder, "cohort.csv")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def one_process_loop(manifest, out_dir):
    """The baseline: every task of every study, in turn, in this process."""
    for row in batch.read_manifest(manifest):
        study_dir = os.path.join(out_dir, row["id"])
        size = batch._size(row)
        blend = batch.task_import(row, study_dir)["blend"]
        for kind, engine, frames in batch.parse_outputs(row["outputs"]):
            if kind == "still":
                batch.task_still(blend, engine, size, os.path.join(study_dir, f"still_{engine}.png"),
                                 batch.output_key(row, "still", engine, list(size)))
                continue
            folder = os.path.join(study_dir, f"{kind}_{engine}")
            plan = batch.task_plan_animation(blend, kind, frames, folder, engine, size)
            batch.task_frames(blend, plan["settings"], folder, plan["todo"])
            batch.task_encode(folder, kind, frames, size, batch.output_key(row, kind, engine, frames, list(size)))


def main():
    with tempfile.TemporaryDirectory(prefix="petct_batch_bench_") as tmp:
        manifest = make_cohort(tmp)
        t = time.perf_counter()
        one_process_loop(manifest, os.path.join(tmp, "loop"))
        baseline = time.perf_counter() - t
        runs = {"one-process loop (baseline)": baseline}
        for workers in (1, 2):
            t = time.perf_counter()
            summary = batch.run_batch(manifest, os.path.join(tmp, f"dask{workers}"), workers=workers,
                                      progress=lambda m: None)
            assert summary["done"] == STUDIES, summary
            runs[f"dask, {workers} local worker(s)"] = time.perf_counter() - t
        for name, seconds in runs.items():
            emit({"bench": "batch", "case": f"{STUDIES} studies x (still + {FRAMES}-frame turntable), {name}",
                  "studies": STUDIES, "frames": STUDIES * FRAMES, "seconds": round(seconds, 2),
                  "studies_per_minute": round(60 * STUDIES / seconds, 2),
                  "frames_per_second": round(STUDIES * FRAMES / seconds, 3),
                  "baseline_seconds": round(baseline, 2), "speedup_vs_baseline": round(baseline / seconds, 2),
                  "cpu_cores": os.cpu_count()})


if __name__ == "__main__":
    main()
