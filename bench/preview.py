"""The preview's speed against its error, after the first paper's Table 1.

Frames per second for five interactions (rotation, TF change, fusion-ratio change,
clipping-plane motion, zoom) at 500x500, interactive and full quality, for a synthetic
256x256x100 CT/PET pair in 16-bit and 8-bit textures and for the real IBSI study; in
the same run EEVEE renders the same frame (the baseline) and the reference ray marcher
gives each quality's RMSE. Also: RMSE against the plane count (a curve, written to
docs/preview_rmse_vs_planes.png), texture memory against the volume sizes, and the
effect of pre-integration on a thin spike.
"""
import os
import statistics
import sys
import tempfile
import time

import bpy
import numpy as np

import petct_fusion
from petct_fusion.addon import commands
from petct_fusion.addon.render import preview
from petct_fusion.addon.scene import render_settings, study
from petct_fusion.addon.core import reference, slicing
from petct_fusion.addon.core.clipping import Clip
from petct_fusion.addon.core.grid import Grid, scaled_affine
from petct_fusion.addon.core.imageio import compare
from petct_fusion.addon.core.records import emit, median_seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data", "ibsi_sts001_petct_mr", "dicom")
SIZE = (500, 500)
FRAMES = int(os.environ.get("PETCT_BENCH_FRAMES", 24))
INTERACTIONS = ("rotation", "tf_change", "fusion_ratio_change", "clip_plane_motion", "zoom")


def synthetic_pair(shape=(256, 256, 100), spacing_mm=(1.5, 1.5, 3.0)):
    """A body-like CT (air, soft tissue, lungs, a bone ring, noise) and a PET with hot
    spots, both 256x256x100, as the paper's test volumes."""
    rng = np.random.default_rng(0)
    i, j, k = np.meshgrid(*[np.linspace(-1, 1, n, dtype=np.float32) for n in shape], indexing="ij")
    body = (i / 0.85) ** 2 + (j / 0.6) ** 2 < 1
    hu = np.full(shape, -1000.0, np.float32)
    hu[body] = 40.0
    hu[body & (((i - 0.35) / 0.25) ** 2 + (j / 0.35) ** 2 < 1)] = -800.0
    hu[body & (((i + 0.35) / 0.25) ** 2 + (j / 0.35) ** 2 < 1)] = -800.0
    r = np.sqrt((i / 0.85) ** 2 + (j / 0.6) ** 2)
    hu[(r > 0.9) & (r < 0.97)] = 700.0
    hu += rng.normal(0, 15, shape).astype(np.float32) * body
    suv = np.where(body, 1.0, 0.0).astype(np.float32)
    for ci, cj, ck, rad in ((0.2, 0.1, 0.0, 0.08), (-0.3, -0.2, 0.4, 0.05), (0.0, 0.3, -0.5, 0.1)):
        suv += 8 * np.exp(-((i - ci) ** 2 + (j - cj) ** 2 + (k - ck) ** 2) / (2 * rad ** 2))
    origin = -0.5 * (np.array(shape) - 1) * np.array(spacing_mm)
    ct = Grid(hu, scaled_affine(spacing_mm, origin), "ct", "HU", -1000.0, -975.0)
    pet = Grid(suv, scaled_affine(spacing_mm, origin), "pet", "SUVbw", 0.0, 0.05)
    return ct, pet


def synthetic_scene(folder):
    from petct_fusion.addon.core import presets
    commands.clear_scene()
    ct, pet = synthetic_pair()
    obj = study.create_study_object([ct, pet], os.path.join(folder, "synthetic.vdb"))
    obj.petct.set_params(presets.default_params())  # what an import shows
    scene = bpy.context.scene
    lo, hi = slicing.study_box([ct, pet])
    study.setup_camera(scene, lo, hi)
    render_settings.setup_world_and_colour(scene)
    return scene, obj


def ibsi_scene(folder):
    blend = os.path.join(folder, "ibsi.blend")
    commands.import_study(os.path.join(SHARED, "CT", "image"), os.path.join(SHARED, "PET", "image"), blend,
                          log=lambda m: None)
    scene = commands.open_blend(blend)
    return scene, study.find_study(scene)


def _orbit(camera: np.ndarray, centre, angle_rad):
    """The camera matrix turned about the world Z axis through the study centre."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rot = np.eye(4)
    rot[:2, :2] = [[c, -s], [s, c]]
    to, back = np.eye(4), np.eye(4)
    to[:3, 3], back[:3, 3] = -centre, centre
    return back @ rot @ to @ camera


def interaction_frames(kind, textures, params, cam, lo, hi):
    """For frame f, the (params, camera, clip keyword arguments) of the interaction."""
    import copy
    centre = (lo + hi) / 2
    for f in range(FRAMES):
        p, c, kw = copy.deepcopy(params), copy.deepcopy(cam), {}
        if kind == "rotation":
            c.matrix_world = _orbit(np.asarray(cam.matrix_world), centre, np.deg2rad(3 * f))
        elif kind == "tf_change":
            p.styles["ct"].spike.centre += 10 * f
            p.styles["pet"].spike.centre *= 1 + 0.02 * f
        elif kind == "fusion_ratio_change":
            p.ratio = f / (FRAMES - 1)
        elif kind == "clip_plane_motion":
            x = lo[0] + (hi[0] - lo[0]) * (0.2 + 0.6 * f / (FRAMES - 1))
            kw["clip"] = Clip(np.eye(4), lo, hi, np.array([1.0, 0.0, 0.0, float(x)]))   # world = object here
        elif kind == "zoom":
            c.lens_mm = cam.lens_mm * (1 + 0.03 * f)
        yield p, c, kw


def time_interaction(kind, textures, params, cam, q, lo, hi, preintegrate=False):
    qual = slicing.quality(q)
    w, h = int(SIZE[0] * qual.resolution_scale), int(SIZE[1] * qual.resolution_scale)
    target = preview.Target(w, h)
    times, planes = [], 0
    try:
        frames = list(interaction_frames(kind, textures, params, cam, lo, hi))
        for p, c, kw in frames[:2]:  # warm-up: shader compile, first texture binds
            target.draw(textures, p, preview.View.from_camera(c), qual, preintegrate=preintegrate, **kw)
            target.sync()
        for p, c, kw in frames:
            t = time.perf_counter()
            plan = target.draw(textures, p, preview.View.from_camera(c), qual, preintegrate=preintegrate, **kw)
            target.sync()
            times.append(time.perf_counter() - t)
            planes = plan.planes
    finally:
        target.free()
    return statistics.median(times), planes


def quality_rmse(textures, params, cam, q, ref):
    qual = slicing.quality(q)
    small = slicing.CameraModel(**{**cam.__dict__, "width": int(SIZE[0] * qual.resolution_scale),
                                   "height": int(SIZE[1] * qual.resolution_scale)})
    image, plan = preview.render_array(textures, params, small, qual)
    if image.shape[:2] != ref.shape[:2]:  # shown scaled up to the viewport, as it is drawn
        image = upscale(image, *ref.shape[:2])
    return compare(image, ref)


def upscale(image, height, width):
    """Bilinear stretch between pixel centres, as the viewport draws the smaller frame."""
    def axis_weights(n_out, n_in):
        x = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0, n_in - 1)
        i0 = np.minimum(np.floor(x).astype(int), n_in - 2) if n_in > 1 else np.zeros(n_out, int)
        return i0, (x - i0)[:, None] if n_in > 1 else np.zeros((n_out, 1))
    r0, fr = axis_weights(height, image.shape[0])
    c0, fc = axis_weights(width, image.shape[1])
    rows = image[r0] * (1 - fr[..., None]) + image[np.minimum(r0 + 1, image.shape[0] - 1)] * fr[..., None]
    return rows[:, c0] * (1 - fc[None]) + rows[:, np.minimum(c0 + 1, image.shape[1] - 1)] * fc[None]


def run_study(label, scene, obj, bits_options):
    bpy.context.view_layer.update()
    cam = study.camera_model(scene, size=SIZE)
    params = obj.petct.to_params()
    t_eevee, _ = median_seconds(lambda: commands.render_image(scene, "eevee", SIZE, 1)[0], repeats=2)
    t_ref, ref = median_seconds(lambda: commands.render_image(scene, "reference", SIZE)[0], repeats=1)
    base = {"bench": "preview", "blender": bpy.app.version_string, "study": label, "size": list(SIZE),
            "gpu": _renderer(), "eevee_seconds": round(t_eevee, 3), "reference_seconds": round(t_ref, 2)}
    for bits in bits_options:
        obj.petct.preview_bits = bits
        textures = preview.study_textures(obj, bits)
        grids = list(textures.grids.values())
        lo, hi = slicing.study_box(grids)
        array_bytes = sum(g.values.size * 4 for g in grids)
        emit({**base, "case": f"{label} {bits}-bit texture memory", "bits": bits,
              "texture_mb": round(textures.texture_bytes / 2 ** 20, 2),
              "float32_arrays_mb": round(array_bytes / 2 ** 20, 2),
              "grids": {k: list(m.size) for k, m in textures.modalities.items()}})
        for q in ("interactive", "full"):
            err = quality_rmse(textures, params, cam, q, ref)
            for kind in INTERACTIONS:
                seconds, planes = time_interaction(kind, textures, params, cam, q, lo, hi)
                emit({**base, "case": f"{label} {bits}-bit {q} {kind}", "bits": bits, "quality": q,
                      "interaction": kind, "seconds_per_frame": round(seconds, 4),
                      "fps": round(1 / seconds, 2), "planes": planes,
                      "eevee_ratio": round(t_eevee / seconds, 1), "rmse": round(err["rmse"], 5),
                      "psnr_db": round(err["psnr_db"], 2)})
            if bits == "16":  # what pre-integration costs (the TF change rebuilds the table)
                for kind in ("rotation", "tf_change"):
                    seconds, planes = time_interaction(kind, textures, params, cam, q, lo, hi, True)
                    emit({**base, "case": f"{label} 16-bit {q} {kind} pre-integrated", "bits": bits,
                          "quality": q, "interaction": kind, "preintegrated": True,
                          "seconds_per_frame": round(seconds, 4), "fps": round(1 / seconds, 2),
                          "planes": planes, "eevee_ratio": round(t_eevee / seconds, 1)})


def thin_spike(records):
    """Pre-integration on a spike thinner than the value step between planes, against a
    converged reference (1/64 voxel), with its cost in frame time."""
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    from helpers import thin_spike_case
    ct, params, cam = thin_spike_case(size=500)
    textures = preview.StudyTextures({"ct": ct})
    t_ref, ref = median_seconds(lambda: reference.render({"ct": ct}, params, cam, step_m=2e-3 / 64), repeats=1)
    t_spec, ref_spec = median_seconds(lambda: reference.render({"ct": ct}, params, cam), repeats=1)
    s = compare(ref_spec, ref)
    emit({"bench": "preview", "case": "thin spike: reference at the SPEC step (1/4 voxel)",
          "size": list(SIZE), "seconds": round(t_spec, 2), "rmse": round(s["rmse"], 5)})
    for q in ("interactive", "full"):
        for pre in (False, True):
            t, (image, plan) = median_seconds(
                lambda: preview.render_array(textures, params, cam, q, preintegrate=pre), repeats=5)
            s = compare(image, ref)
            emit({"bench": "preview", "case": f"thin spike: {q}, {'pre-integrated' if pre else 'plain'}",
                  "size": list(SIZE), "quality": q, "preintegrated": pre, "planes": plan.planes,
                  "seconds_with_readback": round(t, 4), "rmse": round(s["rmse"], 5),
                  "psnr_db": round(s["psnr_db"], 2), "converged_reference_seconds": round(t_ref, 2)})


def _renderer():
    try:
        return gpu_renderer()
    except Exception:
        return "unknown"


def gpu_renderer():
    import gpu
    return gpu.platform.renderer_get()


def rmse_curve(label, scene, obj, records):
    """RMSE against the number of planes (planes per voxel), at 128x128."""
    bpy.context.view_layer.update()
    cam = study.camera_model(scene, size=(128, 128))
    textures = preview.study_textures(obj, "16")
    params = obj.petct.to_params()
    ref = reference.render(textures.grids, params, cam)
    for ppv in (0.125, 0.25, 0.5, 1.0, 2.0, 4.0):
        q = slicing.Quality(f"{ppv} planes/voxel", ppv, 8192, 1.0)
        t, (image, plan) = median_seconds(lambda: preview.render_array(textures, params, cam, q), repeats=3)
        s = compare(image, ref)
        r = {"bench": "preview", "case": f"{label} rmse vs planes: {ppv} planes per voxel", "study": label,
             "size": [128, 128], "planes_per_voxel": ppv, "planes": plan.planes, "seconds": round(t, 4),
             "rmse": round(s["rmse"], 5), "max_abs_error": round(s["max_abs_error"], 4)}
        emit(r)
        records.append(r)


def plot_curve(records, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("preview: matplotlib missing, no plot", file=sys.stderr)
        return
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    for label in sorted({r["study"] for r in records}):
        rows = [r for r in records if r["study"] == label]
        ax.loglog([r["planes"] for r in rows], [r["rmse"] for r in rows], "o-", label=label)
    ax.axhline(0.02, color="grey", ls=":", label="SPEC 7 bound (0.02)")
    ax.set_xlabel("planes drawn")
    ax.set_ylabel("RMSE against the reference")
    ax.set_title("Preview error against plane count (128x128)")
    ax.legend()
    fig.tight_layout()
    tmp = path + ".part.png"
    fig.savefig(tmp)
    os.replace(tmp, path)


def main():
    petct_fusion.register()
    from petct_fusion.addon.host.bundled import ensure_bundled_modules
    ensure_bundled_modules()
    preview.ensure_gpu()
    curve = []
    thin_spike(curve)
    with tempfile.TemporaryDirectory() as tmp:
        scene, obj = synthetic_scene(tmp)
        run_study("synthetic 256x256x100", scene, obj, ("16", "8"))
        rmse_curve("synthetic 256x256x100", scene, obj, curve)
        if os.path.isdir(SHARED):
            scene, obj = ibsi_scene(tmp)
            run_study("IBSI STS-001", scene, obj, ("16",))
            rmse_curve("IBSI STS-001", scene, obj, curve)
    plot_curve(curve, os.path.join(ROOT, "docs", "preview_rmse_vs_planes.png"))


if __name__ == "__main__":
    main()
