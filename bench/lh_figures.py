"""LH figures for the README: the log LH histogram with the proposed regions, and the CT
rendered with the proposed 2D TF (the preview at full quality), for the real CTs.

    .venv/bin/python bench/lh_figures.py [OUT_DIR]     (default: docs/)

Each study is imported (CT only) into a temporary folder, classified, and rendered from its
default camera; prints one JSON record per study with the proposal and the timings.
"""
import os
import shutil
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
STUDIES = {
    "ibsi_sts001": os.path.join(SHARED, "ibsi_sts001_petct_mr", "dicom", "CT", "image"),
    "vtk_headsq": os.path.join(SHARED, "vtk_headsq_ct", "headsq", "quarter.nhdr"),
}
SIZE = (400, 400)


def figure(name, ct_path, out_dir, method="region"):
    import numpy as np
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core.records import emit
    tmp = tempfile.mkdtemp(prefix="petct_lh_")
    try:
        blend = os.path.join(tmp, "study.blend")
        commands.import_study(ct_path, None, blend, log=lambda m: None)
        t = time.perf_counter()
        record = commands.classify_study(blend, method=method)
        seconds = time.perf_counter() - t
        shutil.copy(record["histogram"], os.path.join(out_dir, f"lh_{name}_histogram.png"))
        scene = commands.open_blend(blend)
        obj = study.find_study(scene)
        obj.petct.fusion_ratio = 0.0          # CT only: the classified modality
        image, render_s = commands.render_image(scene, "preview", SIZE, quality="full")
        commands.write_image(image, os.path.join(out_dir, f"lh_{name}_render.png"))
        emit({"bench": "lh_figures", "case": name, "method": method, "classify_seconds": round(seconds, 1),
              "preview_seconds": round(render_s, 2), "boundary_fraction": record["boundary_fraction"],
              "regions": [{**r, "opacity": round(p.opacity, 3)}
                          for r, p in zip(record["regions"], obj.petct.lh_regions)],
              "image_max": round(float(np.max(image)), 3)})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    import petct_fusion
    out_dir = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "docs"))
    os.makedirs(out_dir, exist_ok=True)
    petct_fusion.register()
    for name, path in STUDIES.items():
        if os.path.exists(path):
            figure(name, path, out_dir)


if __name__ == "__main__":
    main()
