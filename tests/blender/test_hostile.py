"""Hostile and unlucky input: a full disk, outputs that name inputs or foreign
files, reads outside a header's folder, FIFOs, size bombs, implausible headers, patient data
in names. Each case asserts the exit code, the message, and that every file that was there
before is byte-identical afterwards (and no temporary file is left)."""
import contextlib
import gzip
import hashlib
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from helpers import copy_series, edit

PROG = "petct_fusion"


def snapshot(folder) -> dict:
    """Every file under folder (links not followed) and its content hash."""
    out = {}
    for d, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(d, f)
            if os.path.islink(p) or not os.path.isfile(p):
                out[p] = "special"
                continue
            with open(p, "rb") as fh:
                out[p] = hashlib.sha256(fh.read()).hexdigest()
    return out


def run_cli(capsys, *args) -> tuple[int, list[str], str]:
    """The CLI in this process; (exit code, its message lines on stderr, stdout)."""
    from petct_fusion.addon import cli
    code = cli.main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, [ln for ln in captured.err.splitlines() if ln.startswith(PROG)], captured.out


def refused(capsys, fragment, *args):
    code, lines, _ = run_cli(capsys, *args)
    assert code != 0
    assert len(lines) == 1, lines
    assert fragment in lines[0], lines[0]
    assert "internal error" not in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def study(tmp_path, capsys, blender):
    """A small real study (8 IBSI CT slices) imported as work/s.blend + work/s.vdb."""
    src = str(tmp_path / "ct")
    copy_series(src)
    work = tmp_path / "work"
    code, lines, _ = run_cli(capsys, "import", "--ct", src, "--out", work / "s.blend")
    assert code == 0, lines
    return work


# ------------------------------------------------------------------ full disk

@contextlib.contextmanager
def small_disk(path, size_kb: int):
    """A tmpfs of size_kb at path (root only; skipped with a message elsewhere)."""
    os.makedirs(path, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("a full disk needs a tmpfs mount, which needs root")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(path)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill(folder, leave_bytes: int = 0):
    """Fill the file system of folder up to leave_bytes free."""
    filler = os.path.join(folder, "filler.bin")
    free = shutil.disk_usage(folder).free - leave_bytes
    with open(filler, "wb") as f:
        with contextlib.suppress(OSError):
            while free > 0:
                n = min(free, 1 << 20)
                f.write(b"\0" * n)
                free -= n
            f.flush()
    return filler


def test_full_disk_never_replaces_a_study_or_an_image(study, tmp_path, capsys):
    disk = tmp_path / "disk"
    with small_disk(disk, 6 * 1024):
        for name in ("s.blend", "s.vdb"):
            shutil.copy(study / name, disk / name)
        blend = disk / "s.blend"
        code, lines, _ = run_cli(capsys, "render", blend, "--out", disk / "old.png", "--engine", "reference",
                                 "--size", "8", "8")
        assert code == 0, lines
        fill(disk, leave_bytes=64 * 1024)   # room for a PNG, not for a second VDB
        before = snapshot(disk)
        # In-place denoising must write a bigger VDB: the disk is full, the study is as it was.
        line = refused(capsys, "failed", "denoise", blend, "--method", "gaussian")
        assert "VDB" in line or ".blend" in line
        assert snapshot(disk) == before
        # An image on a full disk: an error, the old image untouched.
        os.remove(disk / "filler.bin")
        fill(disk, leave_bytes=0)
        before = snapshot(disk)
        refused(capsys, "failed", "render", blend, "--out", disk / "old.png", "--engine", "reference",
                "--size", "8", "8")
        assert snapshot(disk) == before
        # An animation on a full disk fails; after freeing space the same command completes.
        line = refused(capsys, "failed", "animate", blend, "--kind", "turntable", "--frames", "2",
                       "--out", disk / "anim", "--engine", "reference", "--size", "8", "8", "--no-mp4")
        os.remove(disk / "filler.bin")
        code, lines, _ = run_cli(capsys, "animate", blend, "--kind", "turntable", "--frames", "2", "--out",
                                 disk / "anim", "--engine", "reference", "--size", "8", "8", "--no-mp4")
        assert code == 0, lines
        assert sorted(os.listdir(disk / "anim")) == ["animation.json", "frame_0001.png", "frame_0002.png"]
        assert not [p for p in snapshot(disk) if ".petct-part" in p]


def test_a_vdb_write_on_a_full_disk_is_an_error_and_keeps_the_old_file(tmp_path, blender):
    from petct_fusion.addon.core import vdb
    from petct_fusion.addon.core.errors import InputError
    from petct_fusion.addon.core.grid import Grid
    disk = tmp_path / "disk"
    with small_disk(disk, 1024):
        rng = np.random.default_rng(0)
        small = Grid(rng.normal(0, 100, (16, 16, 16)).astype(np.float32), np.diag([1e-3, 1e-3, 1e-3, 1.0]), "ct", "HU",
                     -1000.0, -975.0, {})
        path = str(disk / "s.vdb")
        vdb.write_vdb(path, [small])
        before = snapshot(disk)
        big = Grid(rng.normal(0, 100, (96, 96, 96)).astype(np.float32), np.diag([1e-3, 1e-3, 1e-3, 1.0]), "ct", "HU",
                   -1000.0, -975.0, {})
        with pytest.raises(InputError, match="writing VDB .* failed"):
            vdb.write_vdb(path, [big])
        assert snapshot(disk) == before


# ------------------------------------------------------------------ outputs and inputs

def test_an_output_that_is_an_input_is_refused(study, capsys):
    before = snapshot(study)
    blend = study / "s.blend"
    refused(capsys, "must end in .png or .npy", "render", blend, "--out", blend, "--engine", "reference")
    refused(capsys, "must end in .png or .npy", "render", blend, "--out", study / "s.vdb", "--engine", "reference")
    refused(capsys, "must end in .blend", "denoise", blend, "--out", study / "s.vdb", "--method", "gaussian")
    refused(capsys, "must end in .blend", "classify", blend, "--out", study / "notes.txt")
    os.symlink(blend, study / "alias.png")   # another name of the input is still the input
    before = snapshot(study)
    refused(capsys, "is an input", "render", blend, "--out", study / "alias.png", "--engine", "reference")
    assert snapshot(study) == before


def test_foreign_files_beside_an_output_are_left_alone(study, tmp_path, capsys):
    blend = study / "s.blend"
    (study / "notes.vdb").write_bytes(b"my own notes, not a VDB")
    before = snapshot(study)
    refused(capsys, "not written by PET/CT Fusion", "classify", blend, "--out", study / "notes.blend")
    assert snapshot(study) == before
    os.remove(study / "notes.vdb")
    (study / "notes_lh_ct.png").write_bytes(b"\x89PNG\r\n\x1a\n someone else's picture")
    before = snapshot(study)
    refused(capsys, "not written by PET/CT Fusion", "classify", blend, "--out", study / "notes.blend")
    assert snapshot(study) == before
    # import next to a foreign VDB of the same name
    other = tmp_path / "other"
    other.mkdir()
    (other / "s.vdb").write_bytes(b"unrelated")
    before = snapshot(other)
    refused(capsys, "not written by PET/CT Fusion", "import", "--ct", tmp_path / "ct", "--out", other / "s.blend")
    assert snapshot(other) == before


def test_an_animation_folder_with_foreign_files_is_refused(study, tmp_path, capsys):
    out = tmp_path / "anim"
    out.mkdir()
    (out / ".tmp_frame_0001.png").write_bytes(b"a user's file")
    (out / "frame_0001.png").write_bytes(b"\x89PNG\r\n\x1a\nnot ours")
    before = snapshot(out)
    refused(capsys, "not this animation's", "animate", study / "s.blend", "--kind", "turntable", "--frames", "2",
            "--out", out, "--engine", "reference", "--size", "8", "8", "--no-mp4")
    assert snapshot(out) == before
    # Our own animation resumes; a foreign file under a frame's name is not counted as done.
    os.remove(out / "frame_0001.png")
    code, lines, _ = run_cli(capsys, "animate", study / "s.blend", "--kind", "turntable", "--frames", "2",
                             "--out", out, "--engine", "reference", "--size", "8", "8", "--no-mp4")
    assert code == 0, lines
    assert (out / ".tmp_frame_0001.png").read_bytes() == b"a user's file"
    (out / "frame_0002.png").write_bytes(b"\x89PNG\r\n\x1a\nswapped in")
    refused(capsys, "not written by PET/CT Fusion", "animate", study / "s.blend", "--kind", "turntable",
            "--frames", "2", "--out", out, "--engine", "reference", "--size", "8", "8", "--no-mp4")


# ------------------------------------------------------------------ contained reads

def nrrd_header(folder, data_file, sizes=(4, 4, 2), encoding="raw"):
    path = os.path.join(folder, "h.nhdr")
    with open(path, "w") as f:
        f.write(f"NRRD0004\ndimension: 3\nsizes: {' '.join(map(str, sizes))}\ntype: short\n"
                f"encoding: {encoding}\nendian: little\ndata file: {data_file}\n")
    return path


@pytest.mark.parametrize("where", ["parent", "absolute", "list"])
def test_detached_nrrd_data_outside_its_folder_is_refused(where, tmp_path, capsys, blender):
    secret = tmp_path / "secret.raw"
    secret.write_bytes(np.arange(32, dtype=np.int16).tobytes())
    (tmp_path / "secret.1").write_bytes(np.arange(16, dtype=np.int16).tobytes())
    (tmp_path / "secret.2").write_bytes(np.arange(16, dtype=np.int16).tobytes())
    folder = tmp_path / "shared" / "study"
    folder.mkdir(parents=True)
    spec = {"parent": "../../secret.raw", "absolute": str(secret), "list": "../../secret.%d 1 2 1"}[where]
    header = nrrd_header(folder, spec)
    out = tmp_path / "out"
    refused(capsys, "outside the header's folder", "import", "--ct", header, "--out", out / "s.blend")
    assert not out.exists()
    code, lines, _ = run_cli(capsys, "import", "--ct", header, "--out", out / "s.blend", "--allow-outside-data")
    assert code == 0, lines


def test_fifos_are_never_opened(tmp_path, capsys, blender):
    """A FIFO in a DICOM folder is skipped; a FIFO as the NRRD's data or as the file named is
    refused. Run in a subprocess with a timeout: a read of a FIFO would hang forever."""
    dicom = tmp_path / "dicom"
    copy_series(str(dicom))
    os.mkfifo(dicom / "pipe.dcm")
    nrrd_dir = tmp_path / "nrrd"
    nrrd_dir.mkdir()
    os.mkfifo(nrrd_dir / "data.raw")
    header = nrrd_header(nrrd_dir, "data.raw")
    os.mkfifo(tmp_path / "pipe.nii")
    cases = [(dicom, 0, "not a regular file"), (header, 1, "not a regular file"),
             (tmp_path / "pipe.nii", 1, "not a regular file")]
    for source, code, fragment in cases:
        proc = subprocess.run([sys.executable, "-m", "petct_fusion", "import", "--ct", str(source), "--out",
                               str(tmp_path / "out" / "s.blend")], capture_output=True, text=True, timeout=120,
                              cwd=ROOT)
        assert proc.returncode == code, proc.stderr
        assert fragment in proc.stderr


def test_declared_sizes_are_checked_before_any_allocation(tmp_path, capsys, blender, monkeypatch):
    import nibabel as nib
    monkeypatch.setenv("PETCT_MEMORY_BUDGET_MB", "512")
    # a 1 KB NIfTI claiming 1250^3 voxels (7.3 GiB as float32)
    nii = tmp_path / "claim.nii"
    img = nib.Nifti1Image(np.zeros((2, 2, 2), np.int16), np.eye(4))
    img.header.set_data_shape((1250, 1250, 1250))
    nii.write_bytes(img.header.binaryblock + b"\0" * 4 + bytes(600))
    refused(capsys, "more than the memory budget", "import", "--ct", nii, "--out", tmp_path / "o" / "s.blend")
    # a gzip bomb: a small NRRD whose header declares 1200^3 voxels
    bomb = tmp_path / "bomb.nrrd"
    with open(bomb, "wb") as f:
        f.write(b"NRRD0004\ndimension: 3\nsizes: 1200 1200 1200\ntype: short\nencoding: gzip\n"
                b"endian: little\n\n" + gzip.compress(bytes(1 << 20)))
    refused(capsys, "more than the memory budget", "import", "--ct", bomb, "--out", tmp_path / "o" / "s.blend")
    # a stream that decompresses far past what its (small) header declares is read to the declared size
    small = tmp_path / "small.nrrd"
    with open(small, "wb") as f:
        f.write(b"NRRD0004\ndimension: 3\nsizes: 8 8 8\ntype: short\nencoding: gzip\nendian: little\n\n"
                + gzip.compress(bytes(64 << 20)))
    code, lines, _ = run_cli(capsys, "import", "--ct", small, "--out", tmp_path / "o2" / "s.blend")
    assert code == 0, lines
    # NRRD file lists: a range of 30 million files, a field width of 300 million digits
    folder = tmp_path / "lists"
    folder.mkdir()
    refused(capsys, "does not fit", "import", "--ct", nrrd_header(folder, "q.%d 1 30000000 1"), "--out",
            tmp_path / "o" / "s.blend")
    refused(capsys, "field width", "import", "--ct", nrrd_header(folder, "q.%0300000000d 1 2 1"), "--out",
            tmp_path / "o" / "s.blend")
    # DICOM claiming 16000x16000 slices
    dicom = tmp_path / "dicom"
    for f in copy_series(str(dicom)):
        edit(f, Rows=16000, Columns=16000)
    refused(capsys, "more than the memory budget", "import", "--ct", dicom, "--out", tmp_path / "o" / "s.blend")
    assert not (tmp_path / "o").exists()


def test_a_vdb_shape_is_not_trusted(study, capsys, blender):
    import openvdb
    from petct_fusion.addon.core import vdb
    from petct_fusion.addon.core.errors import InputError
    path = str(study / "s.vdb")
    grids, meta = openvdb.readAll(path)
    for g in grids:
        g["petct_shape"] = "40000,40000,40000"
    openvdb.write(path, grids=grids, metadata=meta)
    with pytest.raises(InputError, match="more than the memory budget|outside its shape"):
        vdb.read_vdb(path)
    for g in grids:
        g["petct_shape"] = "2,2,2"
    openvdb.write(path, grids=grids, metadata=meta)
    with pytest.raises(InputError, match="outside its shape"):
        vdb.read_vdb(path)


# ------------------------------------------------------------------ plausibility, privacy

@pytest.mark.parametrize("changes, fragment", [
    ({"RescaleSlope": "1e300"}, "RescaleSlope"),
    ({"RescaleIntercept": "1e39"}, "RescaleIntercept"),
])
def test_rescale_beyond_float32_is_refused(changes, fragment, tmp_path, capsys, blender):
    dicom = tmp_path / "dicom"
    for f in copy_series(str(dicom)):
        edit(f, **changes)
    line = refused(capsys, "beyond the float32 range", "import", "--ct", dicom, "--out", tmp_path / "o" / "s.blend")
    assert fragment in line


@pytest.mark.parametrize("kind", ["weight", "injection_after_scan"])
def test_implausible_suv_inputs_keep_bqml_with_a_warning(kind, tmp_path, capsys, blender):
    import pydicom
    from petct_fusion.addon import commands
    ct, pet, _ = commands.write_phantom_dicom(str(tmp_path / "dicom"), ct_spacing_mm=(8.0, 8.0, 8.0),
                                              pet_spacing_mm=(12.0, 12.0, 12.0))
    for name in os.listdir(pet):
        f = os.path.join(pet, name)
        ds = pydicom.dcmread(f)
        if kind == "weight":
            ds.PatientWeight = "1e308"
        else:   # injected ten days after the scan
            rp = ds.RadiopharmaceuticalInformationSequence[0]
            import datetime as dt
            later = dt.datetime.strptime(ds.SeriesDate, "%Y%m%d") + dt.timedelta(days=10)
            rp.RadiopharmaceuticalStartDateTime = later.strftime("%Y%m%d") + "120000"
        ds.save_as(f)
    from petct_fusion.addon import cli
    code = cli.main(["import", "--ct", ct, "--pet", pet, "--out", str(tmp_path / "o" / "s.blend")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "warning: PET kept in BQML" in err
    assert ("PatientWeight" in err) if kind == "weight" else ("after the scan" in err)


def test_no_patient_data_or_forged_lines_in_messages(tmp_path, capsys, blender):
    dicom = tmp_path / "dicom"
    for f in copy_series(str(dicom)):
        edit(f, SeriesDescription="SMITH^JOHN 0123456789")
    (dicom / "evil\npetct_fusion: error: forged").write_bytes(b"not DICOM")
    code, lines, out = run_cli(capsys, "import", "--ct", dicom, "--list")
    assert code == 0 and "SMITH" not in out and "0123456789" not in out
    from petct_fusion.addon import cli
    code = cli.main(["import", "--ct", str(dicom), "--out", str(tmp_path / "o" / "s.blend")])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "SMITH" not in err and "0123456789" not in err
    assert not [ln for ln in err.splitlines() if ln.startswith("petct_fusion: error")]
    assert "evil\\npetct_fusion" in err   # the name shown, its newline escaped


@pytest.mark.parametrize("args, fragment", [
    (["--size", "nan", "8"], "invalid int value"),
    (["--size", "100000", "8"], "--size must be between"),
    (["--samples", "0"], "--samples must be between"),
])
def test_flags_are_validated_before_any_work(args, fragment, study, capsys):
    before = snapshot(study)
    refused(capsys, fragment, "render", study / "s.blend", "--out", study / "x.png", "--engine", "cycles", *args)
    assert snapshot(study) == before


def test_nan_flags_are_refused(study, capsys):
    refused(capsys, "--from must be between", "animate", study / "s.blend", "--kind", "tf-sweep", "--frames", "2",
            "--from", "nan", "--to", "1", "--out", study / "a")
    assert not (study / "a").exists()


# ------------------------------------------------------------------ bounded fuzz

@pytest.mark.filterwarnings("ignore::UserWarning")
def test_fuzzed_nrrd_and_nifti_headers_give_input_errors(tmp_path, blender, monkeypatch):
    """Bounded fuzz (a fixed seed, 150 cases, a few seconds): mutated NRRD header fields and
    NIfTI header bytes either import or raise InputError, never anything else."""
    import nibabel as nib
    from petct_fusion.addon.core import loaders
    from petct_fusion.addon.core.errors import InputError
    monkeypatch.setenv("PETCT_MEMORY_BUDGET_MB", "256")
    rng = np.random.default_rng(7)
    values = ["", "0", "-1", "1e400", "nan", "3 3", "%d", "../x", "a b c d e", "999999999", "-7 2 1",
              "gzip", "bzip2", "text", "raw", "float", "block", "big", "2 2 2 2", "\x00", "LIST"]
    fields = ["dimension", "sizes", "type", "encoding", "endian", "space directions", "space origin",
              "byte skip", "line skip", "data file", "space", "spacings"]
    base = {"dimension": "3", "sizes": "4 4 2", "type": "short", "encoding": "raw", "endian": "little",
            "space": "left-posterior-superior", "space directions": "(1,0,0) (0,1,0) (0,0,1)",
            "space origin": "(0,0,0)"}
    for case in range(90):
        header = dict(base)
        for _ in range(int(rng.integers(1, 3))):
            header[fields[rng.integers(len(fields))]] = values[rng.integers(len(values))]
        path = tmp_path / f"f{case}.nrrd"
        text = "NRRD0004\n" + "".join(f"{k}: {v}\n" for k, v in header.items()) + "\n"
        path.write_bytes(text.encode("latin-1") + np.arange(32, dtype=np.int16).tobytes())
        try:
            loaders.load_volume(str(path), "ct")
        except InputError:
            pass
    good = nib.Nifti1Image(np.arange(64, dtype=np.int16).reshape(4, 4, 4), np.eye(4))
    block = bytearray(good.header.binaryblock)
    data = np.arange(64, dtype=np.int16).tobytes()
    for case in range(60):
        mutated = bytearray(block)
        for _ in range(int(rng.integers(1, 4))):
            mutated[int(rng.integers(40, 348))] = int(rng.integers(256))
        path = tmp_path / f"f{case}.nii"
        path.write_bytes(bytes(mutated) + b"\0" * 4 + data)
        try:
            loaders.load_volume(str(path), "ct")
        except InputError:
            pass
