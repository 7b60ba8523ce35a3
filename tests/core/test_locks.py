"""One writer per study (core/locks.py): a lock held by a running process makes a second writer
wait and then refuse in one line; a lock whose process is gone is taken over; the lock goes
with the block that held it, whatever its outcome."""
import json
import os
import socket
import subprocess
import sys

import pytest

from petct_fusion.addon.core import locks
from petct_fusion.addon.core.errors import InputError


def _foreign_lock(blend, pid):
    with open(locks.lock_path(blend), "w") as f:
        json.dump({"pid": pid, "host": socket.gethostname(), "since": 0.0}, f)


def test_a_live_holder_makes_the_second_writer_refuse_after_its_wait(tmp_path, monkeypatch):
    blend = str(tmp_path / "study.blend")
    monkeypatch.setenv("PETCT_LOCK_WAIT_S", "0.4")
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        _foreign_lock(blend, holder.pid)
        with pytest.raises(InputError, match=f"process {holder.pid}.* is writing study.blend"):
            with locks.study_lock(blend):
                pass
        assert os.path.exists(locks.lock_path(blend))       # not ours: left alone
    finally:
        holder.kill()
        holder.wait()


def test_a_stale_lock_is_taken_over_and_the_lock_goes_with_its_block(tmp_path):
    blend = str(tmp_path / "study.blend")
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    _foreign_lock(blend, gone.pid)
    with pytest.raises(RuntimeError):
        with locks.study_lock(blend):
            assert json.load(open(locks.lock_path(blend)))["pid"] == os.getpid()
            with locks.study_lock(blend):                     # a command inside another: the same lock
                raise RuntimeError("the command failed")
    assert not os.path.exists(locks.lock_path(blend))


@pytest.mark.parametrize("value", ["soon", "-1", "1e9"])
def test_a_bad_wait_setting_is_one_line(tmp_path, monkeypatch, value):
    monkeypatch.setenv("PETCT_LOCK_WAIT_S", value)
    with pytest.raises(InputError, match="PETCT_LOCK_WAIT_S"):
        with locks.study_lock(str(tmp_path / "study.blend")):
            pass
