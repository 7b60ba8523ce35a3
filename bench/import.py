"""Import speed and peak memory against SimpleITK's ImageSeriesReader on the same files,
each run in a fresh process (median of 5, the two readers taking turns), cold (the library's
import timed) and warm (imported before the clock), plus the VDB the import writes, sparse and dense.

Cases: the IBSI CT, the gantry-tilt CT, and a 512x512x300 CT series written from the phantom;
then the IBSI CT and the phantom series compressed in each common lossless transfer syntax
(tests/compressed_dicom.py), warm, against the same series uncompressed and against SimpleITK
(GDCM) reading the compressed files, the three taking turns.
Peak memory is the worker process's peak resident set, VmHWM (Python, numpy and the
library included); `volume_mb` is the float32 volume itself, and `idle_worker_mb` a worker that
imports the libraries and reads nothing.
"""
import json
import os

import numpy as np
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
REPEATS = 5   # this VM's first touch of fresh memory varies run to run: medians of several


def _vm_hwm_mb() -> float:
    """Peak resident memory of this process (VmHWM; unlike ru_maxrss it starts anew at exec)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(kind: str, path: str, warm: bool = False):
    """One read in this fresh process. Cold: the reader's library import counts (a user's
    first study in a session); warm: pydicom or SimpleITK imported before the clock (every
    study after that)."""
    if warm:
        import pydicom  # noqa: F401
        import SimpleITK  # noqa: F401
        from petct_fusion.addon.core import loaders  # noqa: F401
    t = time.perf_counter()
    if kind == "ours":
        from petct_fusion.addon.core import loaders
        grid, _ = loaders.load_volume(path, "ct") if path != "-" else (None, None)
        shape = list(grid.shape) if grid is not None else []
    else:
        import SimpleITK as sitk
        shape = []
        if path != "-":
            reader = sitk.ImageSeriesReader()
            files = reader.GetGDCMSeriesFileNames(path, "", False, True)  # recursive
            reader.SetFileNames(files)
            image = reader.Execute()
            arr = sitk.GetArrayViewFromImage(image)
            shape = list(arr.shape[::-1])
    seconds = time.perf_counter() - t
    peak_mb = _vm_hwm_mb()
    print(json.dumps({"seconds": seconds, "peak_rss_mb": peak_mb, "shape": shape}))


def _run(kind, path):
    out = subprocess.run([sys.executable, __file__, "--worker", kind, path], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout.strip().splitlines()[-1]
    return json.loads(out)


def measure(path, kinds=("ours", "sitk")):
    """Per reader, cold and warm ("ours", "ours_warm", ...): (median seconds, median peak MB,
    shape), the readers taking turns so that a slow spell of the machine falls on both."""
    kinds = [k for kind in kinds for k in (kind, f"{kind}_warm")]
    runs = {kind: [] for kind in kinds}
    for _ in range(REPEATS):
        for kind in kinds:
            runs[kind].append(_run(kind, path))
    return {kind: (statistics.median(r["seconds"] for r in rs), statistics.median(r["peak_rss_mb"] for r in rs),
                   rs[0]["shape"]) for kind, rs in runs.items()}


COMPRESSED = ("JPEGLosslessSV1", "JPEGLSLossless", "JPEG2000Lossless", "RLELossless")


def measure_compressed(compressed: str, plain: str) -> dict:
    """Warm medians: ours on the compressed and on the uncompressed series, SimpleITK on the
    compressed one, taking turns."""
    runs = {"ours": [], "plain": [], "sitk": []}
    for _ in range(REPEATS):
        runs["ours"].append(_run("ours_warm", compressed))
        runs["plain"].append(_run("ours_warm", plain))
        runs["sitk"].append(_run("sitk_warm", compressed))
    return {k: statistics.median(r["seconds"] for r in rs) for k, rs in runs.items()}


def compressed_records(label: str, plain: str, tmp: str):
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    import compressed_dicom
    from petct_fusion.addon.core.records import emit
    size_plain = _folder_mb(plain)
    for name in COMPRESSED:
        folder = compressed_dicom.write_series(plain, os.path.join(tmp, name), compressed_dicom.BY_NAME[name])
        t = measure_compressed(folder, plain)
        emit({"bench": "import", "case": f"{label} {name}", "syntax": name, "warm_seconds": round(t["ours"], 3),
              "uncompressed_warm_seconds": round(t["plain"], 3),
              "time_ratio_vs_uncompressed": round(t["ours"] / t["plain"], 3),
              "simpleitk_warm_seconds": round(t["sitk"], 3),
              "warm_time_ratio_vs_simpleitk": round(t["ours"] / t["sitk"], 3),
              "files_mb": round(_folder_mb(folder), 1), "uncompressed_files_mb": round(size_plain, 1)})
        shutil.rmtree(folder)


def _folder_mb(folder: str) -> float:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(folder) for f in fs) / 1e6


def phantom_series(folder):
    """A 512x512x300 CT series of the NEMA phantom (about 0.62 x 0.50 x 0.67 mm voxels)."""
    from petct_fusion.addon.core import dicom_write, phantom
    lo, hi = phantom.bounding_box_mm()
    spacing = (hi - lo) / (np.array([512, 512, 300]) + 0.5)  # exactly 512x512x300 voxels
    ph = phantom.make_phantom(ct_spacing_mm=spacing, pet_spacing_mm=(8, 8, 8), noise=False)
    assert ph.ct.shape == (512, 512, 300), ph.ct.shape
    dicom_write.write_ct_series(ph.ct, folder, dicom_write.StudyInfo.new())
    return folder


def main():
    import bpy  # noqa: F401 - for the VDB figures (OpenVDB is Blender's)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _vdb import sparse_and_dense
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.records import emit
    idle = measure("-")
    idle_ours, idle_sitk = idle["ours"][1], idle["sitk"][1]
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("ibsi_sts001 CT", os.path.join(SHARED, "ibsi_sts001_petct_mr", "dicom", "CT", "image")),
                 ("gantry-tilt CT", os.path.join(SHARED, "ct_gantry_tilt_ge")),
                 ("phantom CT 512x512x300", None)]
        for label, path in cases:
            if path is None:
                path = phantom_series(os.path.join(tmp, "phantom"))
            elif not os.path.exists(path):
                continue
            both = measure(path)
            (t_ours, m_ours, shape), (t_sitk, m_sitk, shape_sitk) = both["ours"], both["sitk"]
            t_ours_warm, t_sitk_warm = both["ours_warm"][0], both["sitk_warm"][0]
            grid, _ = loaders.load_volume(path, "ct")
            with tempfile.TemporaryDirectory() as vtmp:
                vdb_figures = sparse_and_dense(grid, vtmp)
            emit({"bench": "import", "case": label, "shape": shape, "simpleitk_shape": shape_sitk,
                  "seconds": round(t_ours, 3), "simpleitk_seconds": round(t_sitk, 3),
                  "time_ratio_vs_simpleitk": round(t_ours / t_sitk, 3),
                  "warm_seconds": round(t_ours_warm, 3), "simpleitk_warm_seconds": round(t_sitk_warm, 3),
                  "warm_time_ratio_vs_simpleitk": round(t_ours_warm / t_sitk_warm, 3),
                  "peak_rss_mb": round(m_ours, 1), "simpleitk_peak_rss_mb": round(m_sitk, 1),
                  "memory_ratio_vs_simpleitk": round(m_ours / m_sitk, 3),
                  "idle_worker_mb": round(idle_ours, 1), "simpleitk_idle_worker_mb": round(idle_sitk, 1),
                  "volume_mb": round(grid.values.size * 4 / 1e6, 1), **vdb_figures})
            if label != "gantry-tilt CT":
                compressed_records(label, path, os.path.join(tmp, "compressed"))


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        kind = sys.argv[2]
        worker(kind.removesuffix("_warm"), sys.argv[3], warm=kind.endswith("_warm"))
    else:
        main()
