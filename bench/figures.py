"""Stills for the README, one per figure of the paper, rendered by the preview at full quality
(the GPU slicing renderer; SPEC-checked against the reference in the tests).

    .venv/bin/python bench/figures.py [OUT_DIR]      (default: docs/)

- fig_lung_vessels.png: a spike on the lung vessels of vtkjs_lidc2_chest_ct (1.4 mm; its values
  are 8-bit, not HU: parenchyma about 30-50, vessels 60-100, soft tissue 125), the anterior
  30% clipped away; read here from its VTK.js files (a benchmark-only reader);
- fig_pet_brain_skull.png: PET brain in a CT skull (core/phantom.head_phantom), bone spike
  and PET uptake fused 50/50, the front half clipped away;
- fig_fusion_70_30.png: ibsi_sts001 CT and PET, the default look, PET 70 / CT 30;
- fig_bone.png: a bone spike on ibsi_sts001 CT (the LH boundary TF is docs/lh_*_render.png);
- fig_orthogonal.png: axial, coronal and sagittal slabs of the fused ibsi_sts001 study.
Prints one JSON record per image (seconds, size).
"""
import os
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(ROOT))

SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
IBSI = os.path.join(SHARED, "ibsi_sts001_petct_mr", "dicom")
SIZE = (420, 420)


def _render(scene, obj, name, out_dir, camera=None, **options):
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.core.records import emit
    t = time.perf_counter()
    if camera is None:
        image, _ = commands.render_image(scene, "preview", SIZE, quality="full")
    else:
        image, _ = preview.render_array(preview.study_textures(obj), obj.petct.to_params(), camera, "full",
                                        **options)
    seconds = time.perf_counter() - t
    if name:
        commands.write_image(image, os.path.join(out_dir, name))
        emit({"bench": "figures", "case": name, "seconds": round(seconds, 2), "size": list(image.shape[1::-1])})
    return image


def _study(tmp, name, ct_path=None, pet_path=None, grids=None):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    blend = os.path.join(tmp, f"{name}.blend")
    if grids is not None:
        commands.build_study(grids, blend)
    else:
        commands.import_study(ct_path, pet_path, blend, log=lambda m: None)
    scene = commands.open_blend(blend)
    return scene, study.find_study(scene)


def _lidc_grid():
    """vtkjs_lidc2_chest_ct as a grid: index.json plus one gzip'd Uint8 array, x fastest; its
    slices run feet to head, so k is flipped to LPS (superior up)."""
    import gzip
    import json
    from petct_fusion.addon.core.grid import Grid, scaled_affine
    folder = os.path.join(SHARED, "vtkjs_lidc2_chest_ct", "LIDC2.vti")
    meta = json.load(open(os.path.join(folder, "index.json")))
    ref = meta["pointData"]["arrays"][0]["data"]["ref"]
    ext = meta["extent"]
    dims = (ext[5] + 1, ext[3] + 1, ext[1] + 1)
    raw = gzip.open(os.path.join(folder, ref["basepath"], ref["id"] + ".gz")).read()
    values = np.frombuffer(raw, np.uint8).reshape(dims).transpose(2, 1, 0).astype(np.float32)
    affine = scaled_affine(meta["spacing"])
    affine[2, 2] *= -1
    return Grid(np.ascontiguousarray(values), affine, "ct", "8-bit", background=0.0, empty_below=5.0)


def _bone_only(obj):
    """A bone spike that leaves soft tissue clear (Slicer's CT-Bone, which the preset follows,
    rises from -16 HU and shows muscle faintly)."""
    ct = obj.petct.ct
    ct.centre, ct.left_width, ct.right_width, ct.alpha_min, ct.alpha_max = 800.0, 450.0, 2000.0, 0.0, 0.4
    ct.window_lo, ct.window_hi = 200.0, 1600.0


def _apply(obj, preset_name):
    from petct_fusion.addon.core import presets
    modality, style = presets.preset(preset_name)
    getattr(obj.petct, modality).set_style(style)


def main():
    import petct_fusion
    from petct_fusion.addon.core import phantom, slicing
    out_dir = os.path.abspath(sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "docs"))
    os.makedirs(out_dir, exist_ok=True)
    petct_fusion.register()
    tmp = tempfile.mkdtemp(prefix="petct_fig_")
    try:
        scene, obj = _study(tmp, "chest", grids=[_lidc_grid()])
        ct = obj.petct.ct
        ct.centre, ct.left_width, ct.right_width, ct.alpha_min, ct.alpha_max = 75.0, 25.0, 20.0, 0.0, 0.3
        ct.window_lo, ct.window_hi = 0.0, 160.0
        obj.petct.fusion_ratio, obj.petct.clip_min = 0.0, (0.0, 0.3, 0.0)
        _render(scene, obj, "fig_lung_vessels.png", out_dir)

        scene, obj = _study(tmp, "head", grids=list(phantom.head_phantom()))
        _bone_only(obj)
        obj.petct.clip_min = (0.0, 0.45, 0.0)   # the front half cut away: the brain in the skull
        obj.petct.pet.centre, obj.petct.pet.left_width, obj.petct.pet.right_width = 7.0, 3.0, 6.0
        obj.petct.pet.alpha_max, obj.petct.pet.window_lo, obj.petct.pet.window_hi = 0.3, 0.0, 9.0
        obj.petct.fusion_ratio = 0.5
        _render(scene, obj, "fig_pet_brain_skull.png", out_dir)

        scene, obj = _study(tmp, "ibsi", os.path.join(IBSI, "CT", "image"), os.path.join(IBSI, "PET", "image"))
        obj.petct.fusion_ratio = 0.7
        _render(scene, obj, "fig_fusion_70_30.png", out_dir)
        p = obj.petct
        from petct_fusion.addon.render import preview
        lo, hi = slicing.study_box(list(preview.study_textures(obj).grids.values()))
        panels = []
        from petct_fusion.addon.scene import study
        for view in ("axial", "coronal", "sagittal"):
            p.clip_min, p.clip_max = slicing.slab_clip(view, 0.5, 0.08)
            clip = study.clip_of(obj)
            cam = slicing.orthogonal_camera(*clip.world_box(), view, 280, 280)
            panels.append(_render(scene, obj, None, out_dir, cam, clip=clip))
        from petct_fusion.addon import commands
        commands.write_image(np.concatenate(panels, axis=1), os.path.join(out_dir, "fig_orthogonal.png"))
        p.fusion_ratio, p.clip_min, p.clip_max = 0.0, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
        _bone_only(obj)
        _render(scene, obj, "fig_bone.png", out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
