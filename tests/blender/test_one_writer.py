"""One writer per study through the commands: two `segment` runs on one study at once both add
their VOI (the second waits for the first), and a study another command holds is refused in one
line after the wait, the files untouched."""
import hashlib
import json
import os
import socket
import subprocess
import sys

from conftest import ROOT, import_phantom, run_python


def _sha(folder):
    """sha256 of every file under folder, by its path."""
    out = {}
    for root, _dirs, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            out[os.path.relpath(path, folder)] = hashlib.sha256(open(path, "rb").read()).hexdigest()
    return out


def test_two_segment_runs_at_once_keep_both_vois(blender, tmp_path_factory):
    from petct_fusion.addon import commands
    blend = import_phantom(tmp_path_factory, "writers", 4, 8)[0]
    runs = [subprocess.Popen([sys.executable, "-m", "petct_fusion", "segment", blend, "--sphere", "0", "0", str(z), "12"],
                             cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for z in (-20, 20)]
    outs = [r.communicate(timeout=300) for r in runs]
    assert [r.returncode for r in runs] == [0, 0], [o[1] for o in outs]
    names = sorted(s["segment"] for s in commands.stats_file(blend)["segments"])
    assert names == ["sphere 1", "sphere 2"]
    assert not [n for n in os.listdir(os.path.dirname(blend)) if n.endswith(".petct-lock")]


def test_a_study_another_command_holds_is_refused_in_one_line(blender, tmp_path_factory):
    from petct_fusion.addon.core import locks
    blend = import_phantom(tmp_path_factory, "held", 4, 8)[0]
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with open(locks.lock_path(blend), "w") as f:
            json.dump({"pid": holder.pid, "host": socket.gethostname(), "since": 0.0}, f)
        before = _sha(os.path.dirname(blend))
        proc = run_python(["-m", "petct_fusion", "segment", blend, "--sphere", "0", "0", "0", "10"],
                          env={"PETCT_LOCK_WAIT_S": "1"})
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "vulkan" not in ln.lower()
                 and not ln.startswith(("Error: Not freed", "Color management"))]
        assert proc.returncode != 0 and len(lines) == 1 and "is writing study.blend" in lines[0], proc.stderr
        assert _sha(os.path.dirname(blend)) == before
    finally:
        holder.kill()
        holder.wait()
