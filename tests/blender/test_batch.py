"""The batch command on a real Dask cluster: a scheduler and two workers started
from this environment on 127.0.0.1, a manifest of three studies (two good, one corrupt) with
a 12-frame turntable (reference engine, slow enough to kill a worker mid-animation) split over
the workers; one worker is killed mid-run; a rerun
recomputes nothing."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from helpers import copy_series

pytest.importorskip("distributed")


@pytest.fixture
def cluster(tmp_path):
    """`dask scheduler` and two `dask worker` processes (no nanny: a killed worker stays dead)."""
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env)]
    deadline = time.time() + 60
    while not sched_file.exists() and time.time() < deadline:
        time.sleep(0.2)
    assert sched_file.exists(), "the scheduler did not start"
    address = json.loads(sched_file.read_text())["address"]
    workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                 "--no-nanny", "--no-dashboard", "--name", f"w{n}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT, env=env)
               for n in range(2)]
    procs += workers
    try:
        yield address, workers
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def _manifest(tmp_path):
    good_a, good_b, bad = tmp_path / "a", tmp_path / "b", tmp_path / "bad"
    copy_series(str(good_a))
    copy_series(str(good_b), n=4)
    bad.mkdir()
    (bad / "x.dcm").write_bytes(b"DICM" + bytes(200))
    manifest = tmp_path / "cohort.csv"
    manifest.write_text("id,ct,pet,outputs,size\n"
                        "a,a,,still:preview;turntable:12:reference,48x48\n"
                        "b,b,,still:preview,48x48\n"
                        "bad,bad,,still:preview,48x48\n")
    return manifest


def _batch(manifest, out, address, timeout=600):
    return subprocess.Popen([sys.executable, "-m", "petct_fusion", "batch", str(manifest), "--out", str(out),
                             "--scheduler", address, "--retries", "2"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT)


def _files(folder):
    out = {}
    for d, _, fs in os.walk(folder):
        for f in fs:
            p = os.path.join(d, f)
            out[os.path.relpath(p, folder)] = os.stat(p).st_mtime_ns
    return out


def test_a_cohort_completes_with_a_worker_killed_and_resumes_without_recomputing(cluster, tmp_path):
    address, workers = cluster
    manifest = _manifest(tmp_path)
    out = tmp_path / "out"
    proc = _batch(manifest, out, address)
    frames_dir = out / "a" / "turntable_reference"
    deadline, killed = time.time() + 300, False
    while time.time() < deadline and proc.poll() is None:
        if frames_dir.is_dir() and len([f for f in os.listdir(frames_dir) if f.startswith("frame_")]) >= 2:
            workers[0].kill()            # a worker dies mid-animation
            workers[0].wait(timeout=30)
            killed = True
            break
        time.sleep(0.05)
    assert killed, "the worker was killed while frames were being rendered"
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    status = {r["id"]: r for r in summary["studies"]}
    assert status["a"]["status"] == "done" and status["b"]["status"] == "done"
    assert status["bad"]["status"] == "failed" and status["bad"]["error"]
    frames = sorted(f for f in os.listdir(frames_dir) if f.startswith("frame_"))
    assert len(frames) == 12 and (frames_dir / "turntable.mp4").is_file()
    assert (out / "a" / "still_preview.png").is_file() and (out / "b" / "still_preview.png").is_file()
    assert not [p for p in _files(out) if ".petct-part" in p], "no partial file under any name"
    assert (out / "summary.csv").read_text().count("\n") == 4
    # Rerun: nothing recomputed (outputs untouched), the bad study reported again.
    before = {p: t for p, t in _files(out).items() if not p.startswith("summary")}
    proc = _batch(manifest, out, address)
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr[-3000:]
    again = {r["id"]: r["status"] for r in json.loads(stdout)["studies"]}
    assert again == {"a": "skipped", "b": "skipped", "bad": "failed"}
    assert {p: t for p, t in _files(out).items() if not p.startswith("summary")} == before


def test_manifest_errors_are_input_errors(tmp_path):
    from petct_fusion.addon import batch
    from petct_fusion.addon.core.errors import InputError
    bad = tmp_path / "m.csv"
    bad.write_text("id,ct\nx,a\nx,b\n")
    with pytest.raises(InputError, match="appears twice"):
        batch.read_manifest(str(bad))
    bad.write_text("id,ct,outputs\n../up,a,still:preview\n")
    with pytest.raises(InputError, match="letters, digits"):
        batch.read_manifest(str(bad))
    bad.write_text("id,ct,outputs\nx,a,movie:3\n")
    with pytest.raises(InputError, match="is not still"):
        batch.read_manifest(str(bad))
    assert batch.parse_outputs("still:eevee;turntable:12:eevee") == [("still", "eevee", 0), ("turntable", "eevee", 12)]
    bad.write_text("id,ct,outputs\nx,a,stats\n")
    with pytest.raises(InputError, match="stats needs a segmentation"):
        batch.read_manifest(str(bad))


def test_without_a_scheduler_a_local_cluster_runs_the_cohort(tmp_path):
    """The default: `batch` starts a LocalCluster itself (from a process that has bpy loaded,
    whose workers must still find the bpy module)."""
    copy_series(str(tmp_path / "a"), n=4)
    manifest = tmp_path / "one.json"
    manifest.write_text(json.dumps([{"id": "a", "ct": "a", "outputs": "still:reference", "size": "24x24"}]))
    proc = subprocess.run([sys.executable, "-m", "petct_fusion", "batch", str(manifest), "--out",
                           str(tmp_path / "out"), "--workers", "1"], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads(proc.stdout)["done"] == 1
    assert "dashboard" in proc.stderr
    assert (tmp_path / "out" / "a" / "still_reference.png").is_file()


def test_stats_of_a_segmented_cohort_land_in_the_summary(tmp_path):
    """A row with a segmentation column and the stats output: stats.csv beside the study and
    each segment's SUVmax, SUVpeak, MTV and TLG in the summary (the stats output)."""
    from conftest import shared_data_path
    root = shared_data_path("ibsi_sts001_petct_mr")
    manifest = tmp_path / "seg.json"
    manifest.write_text(json.dumps([{"id": "sts001", "ct": f"{root}/dicom/CT/image", "pet": f"{root}/dicom/PET/image",
                                     "segmentation": f"{root}/dicom/CT/mask/RS.dcm", "outputs": "stats"}]))
    proc = subprocess.run([sys.executable, "-m", "petct_fusion", "batch", str(manifest), "--out",
                           str(tmp_path / "out"), "--workers", "1"], capture_output=True, text=True,
                          timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (row,) = json.loads(proc.stdout)["studies"]
    (gtv,) = row["stats"]
    assert gtv["segment"] == "GTV_Mass_CT" and gtv["suv_max"] == pytest.approx(7.91, abs=0.01)
    assert {"suv_peak", "mtv_abs_ml", "tlg_abs", "volume_ml"} <= set(gtv)
    assert (tmp_path / "out" / "sts001" / "stats.csv").read_text().startswith("segment,")
