"""LH tracking on the GPU (addon/render/lh_gpu.py, compute shaders through Blender's gpu module)
against the numpy reference, voxel by voxel: phantoms, a real CT, slabs, the worker-thread
hand-off of the operator, and the command line's --device."""
import json

import numpy as np
import pytest

from conftest import import_phantom, run_python, shared_data_path
from petct_fusion.addon.core import jobs, lh, lh_histogram, phantom
from petct_fusion.addon.core.grid import Grid


@pytest.fixture(scope="module")
def gpu_tracker(blender):
    from petct_fusion.addon.render import lh_gpu
    tracker, why = lh_gpu.tracker("auto")
    assert tracker is not None, why   # every Blender line we support has compute shaders (llvmpipe too)
    return tracker


def _agreement(reference, result):
    """The GPU result against the reference: the same boundary voxels, and the spread of
    their FL/FH differences (value units)."""
    np.testing.assert_array_equal(result.boundary, reference.boundary)
    b = reference.boundary
    inner_equal = np.array_equal(result.fl[~b], reference.fl[~b]) and np.array_equal(result.fh[~b], reference.fh[~b])
    d = np.maximum(np.abs(result.fl - reference.fl), np.abs(result.fh - reference.fh))[b]
    return inner_equal, d


@pytest.mark.parametrize("method", ["region", "gradient"])
def test_gpu_tracks_like_the_reference_on_the_lh_phantom(gpu_tracker, method):
    grid, truth, dist = phantom.nested_spheres(n=48, noise=5.0, seed=1)
    s = lh.LHSettings(method=method)
    cpu = lh.classify(grid, s)
    gpu = lh.classify(grid, s, tracker=gpu_tracker)
    assert gpu.tracked_on == "gpu" and cpu.tracked_on == "cpu"
    inner_equal, d = _agreement(cpu, gpu)
    assert inner_equal and len(d) > 1000
    assert d.max() < 0.01                      # float32 on both sides: round-off only
    assert lh_histogram.pair_accuracy(gpu, truth, dist) == pytest.approx(lh_histogram.pair_accuracy(cpu, truth, dist), abs=1e-3)


def test_gpu_tracks_like_the_reference_on_a_real_ct(gpu_tracker):
    from petct_fusion.addon.core import loaders
    ct = loaders.load_volume(shared_data_path("ibsi_sts001_petct_mr", "dicom", "CT", "image"), "ct")[0]
    grid = Grid(ct.values[:, :, 20:40], ct.affine, ct.modality, ct.units)   # 20 slices through the tumour
    cpu = lh.classify(grid)
    gpu = lh.classify(grid, tracker=gpu_tracker)
    inner_equal, d = _agreement(cpu, gpu)
    assert inner_equal and cpu.boundary.mean() > 0.1
    # A float32 step can end a track one step earlier or later where a stop rule is met to
    # round-off; that is rare, and the rest agrees to round-off.
    assert (d > 1.0).mean() < 1e-3
    assert np.quantile(d, 0.99) < 0.05


def test_gpu_slabs_and_worker_thread_give_the_same_result(gpu_tracker):
    """The shader tracks in the volume's coordinates, not its window's: the slab layout does
    not change float32 round-off, so slabs give the whole volume's result to the bit."""
    grid = phantom.torso_phantom((48, 40, 60), spacing_mm=(8.0, 8.0, 1.0), noise_hu=10.0)
    whole = lh.classify(grid, tracker=gpu_tracker)
    slabs = lh.classify(grid, tracker=gpu_tracker, slab_voxels=48 * 40)
    np.testing.assert_array_equal(slabs.boundary, whole.boundary)
    np.testing.assert_array_equal(slabs.fl, whole.fl)
    np.testing.assert_array_equal(slabs.fh, whole.fh)
    # From a worker (the operator's job) the GPU work runs on the main thread, which polls.
    job = jobs.Job(lambda progress: lh.classify(grid, progress=progress, tracker=gpu_tracker,
                                                slab_voxels=48 * 40)).start()
    while not job.wait(0.02):
        jobs.run_main_thread_calls()
    assert job.error is None, job.error
    np.testing.assert_array_equal(job.result.fl, slabs.fl)
    np.testing.assert_array_equal(job.result.fh, slabs.fh)


def test_cli_classifies_on_either_device_alike(blender, tmp_path_factory, tmp_path):
    blend = import_phantom(tmp_path_factory, "classify_device", 4, 8)[0]
    from petct_fusion.addon.core import vdb
    grids = {}
    for device in ("cpu", "gpu"):
        out = tmp_path / f"{device}.blend"
        proc = run_python(["-m", "petct_fusion", "classify", blend, "--device", device, "--out", str(out)])
        assert proc.returncode == 0, proc.stderr
        record = json.loads(proc.stdout.strip().splitlines()[-1])
        assert record["tracked_on"] == device
        grids[device] = vdb.read_vdb(record["vdb"], ["ct_fl", "ct_fh"])
    for name in ("ct_fl", "ct_fh"):
        d = np.abs(grids["cpu"][name].values - grids["gpu"][name].values)
        assert (d > 1.0).mean() < 1e-3 and np.quantile(d, 0.999) < 0.05
    proc = run_python(["-m", "petct_fusion", "classify", blend, "--device", "tpu"])
    assert proc.returncode != 0 and "--device" in proc.stderr


def test_gpu_seed_layout_and_dispatch_rows_do_not_change_the_result(gpu_tracker, monkeypatch):
    """The seeds are compacted into rows of a 2D texture and dispatched in rows of work
    groups; narrow rows and few groups per row (as a large slab meets the limits) give the
    same FL/FH to the bit."""
    from petct_fusion.addon.render import lh_gpu
    grid, _, _ = phantom.nested_spheres(n=32, noise=5.0, seed=3)
    wide = lh.classify(grid, tracker=gpu_tracker)
    monkeypatch.setattr(lh_gpu, "MAX_GROUPS_X", 3)
    monkeypatch.setattr(lh_gpu, "_texel_rows", lambda count: (7, -(-count // 7)))
    narrow = lh.classify(grid, tracker=gpu_tracker)
    assert wide.boundary.sum() > 3 * 64   # more seeds than three groups hold: several rows
    np.testing.assert_array_equal(narrow.fl, wide.fl)
    np.testing.assert_array_equal(narrow.fh, wide.fh)


def test_gpu_field_windows_go_to_the_texture_without_a_copy(gpu_tracker, monkeypatch):
    """The field windows live in gpu.types.Buffer memory (lh_gpu.FieldBuffers): each slab's
    texture is made from the window itself, not from a copy of it."""
    from petct_fusion.addon.render import lh_gpu
    handed_over = []
    upload = lh_gpu._upload

    def recording_upload(array, fmt):
        handed_over.append(lh_gpu.FieldBuffers.owner(array) is not None)
        return upload(array, fmt)
    monkeypatch.setattr(lh_gpu, "_upload", recording_upload)
    grid = phantom.torso_phantom((48, 40, 60), spacing_mm=(8.0, 8.0, 1.0), noise_hu=10.0)
    lh.classify(grid, tracker=gpu_tracker, slab_voxels=48 * 40 * 8)
    assert len(handed_over) >= 2 and all(handed_over)   # both alternating windows
    assert lh_gpu.FieldBuffers.owner(np.zeros((4, 4), np.float32)) is None


def _resident_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))


def test_gpu_tracker_leaves_no_field_texture_behind(gpu_tracker):
    """A texture still bound when its last reference goes lives on in the driver until the
    next dispatch (on llvmpipe in host memory: a slab's whole field, 272 MB for a 512x512
    CT, beside the next slab's filters). The tracker unbinds it: tracking a 64 MB field
    leaves the process no larger."""
    from petct_fusion.addon.render import lh_gpu
    field = lh_gpu.FieldBuffers.allocate(256 * 256 * 64 * 4).reshape(256, 256, 64, 4)
    field[...] = np.random.default_rng(0).random(field.shape, dtype=np.float32)
    boundary = np.zeros((256, 256, 32), bool)
    boundary[::9, ::7, ::5] = True
    settings = lh.TrackSettings()
    small = np.ascontiguousarray(field[:8, :8])
    gpu_tracker(small, boundary[:8, :8], 16, (1.0, 1.0, 1.0), 0.01, settings)   # the shader compiled
    before = _resident_mb()
    fl, fh = gpu_tracker(field, boundary, 16, (1.0, 1.0, 1.0), 0.01, settings)
    assert len(fl) == boundary.sum() and np.all(fl <= fh)
    assert _resident_mb() - before < 24   # the 64 MB texture is gone
