"""Build the installable extension zip(s) under dist/ with Blender's own extension tool.

Fetches the pinned third-party wheels (requirements/wheels.txt) into wheels/, then runs
the ``blender_ext.py build`` command that ships inside Blender (here: inside the bpy
module), as ``blender --command extension build`` would.
"""
import argparse
import glob
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def blender_ext_tool() -> str:
    # Found by path: importing bpy would start Blender for nothing.
    import sysconfig
    site = sysconfig.get_paths()["purelib"]
    found = glob.glob(os.path.join(site, "bpy", "*", "scripts", "addons_core",
                                   "bl_pkg", "cli", "blender_ext.py"))
    if not found:
        sys.exit("build: Blender's extension tool (blender_ext.py) not found in the bpy module")
    return found[0]


# Every Python a supported Blender runs on, and who runs it; each has its
# requirements/wheels-cp3XX.txt. Official builds bundle their Python; Linux distributions
# build Blender on the system Python (Debian sid, Fedora 43, Arch: 3.14).
PYTHONS = {
    "3.11": "Blender 4.5 LTS (official builds)",
    "3.13": "Blender 5.x (official builds)",
    "3.14": "Blender in Linux distributions (Debian, Fedora, Arch)",
}
# Blender platform -> the wheel platform tags its wheels may carry, newest last.
PLATFORMS = {
    "linux-x64": ("manylinux_2_17_x86_64", "manylinux_2_28_x86_64"),
    "linux-arm64": ("manylinux_2_17_aarch64", "manylinux_2_28_aarch64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_11_0_arm64", "macosx_14_0_arm64"),
}


def _pip_download(dest, req_file, extra=(), check=True) -> bool:
    proc = subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                           "--no-deps", "--only-binary=:all:", "-d", dest, *extra, "-r", req_file],
                          capture_output=not check)
    if check and proc.returncode:
        sys.exit(f"build: pip download failed for {req_file}")
    return proc.returncode == 0


def fetch_wheels() -> set[str]:
    wheels = os.path.join(ROOT, "wheels")
    os.makedirs(wheels, exist_ok=True)
    _pip_download(wheels, os.path.join(ROOT, "requirements", "wheels.txt"))
    for py in PYTHONS:
        req = os.path.join(ROOT, "requirements", f"wheels-cp{py.replace('.', '')}.txt")
        if not os.path.isfile(req):
            sys.exit(f"build: no {os.path.basename(req)} for Python {py} ({PYTHONS[py]})")
        for tags in PLATFORMS.values():
            extra = ["--python-version", py]
            for tag in tags:
                extra += ["--platform", tag]
            if not _pip_download(wheels, req, extra, check=False):
                sys.exit(f"build: no wheel in {os.path.basename(req)} for Python {py} on {tags}")
    return {f"./wheels/{f}" for f in os.listdir(wheels) if f.endswith(".whl")}


def check_manifest(fetched: set[str]):
    """The manifest must list exactly the wheels fetched (nothing missing, nothing stale),
    its platforms must be PLATFORMS, and each binary wheel set must cover every Python of
    PYTHONS on every platform (Blender refuses an extension whose wheels leave out its
    Python: "This Python version (3.14) isn't compatible with (3.13, 3.11)")."""
    import tomllib
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        manifest = tomllib.load(f)
    listed = set(manifest.get("wheels", []))
    if sorted(manifest.get("platforms", [])) != sorted(PLATFORMS):
        sys.exit(f"build: manifest platforms {manifest.get('platforms')} differ from {sorted(PLATFORMS)}")
    missing = uncovered(listed)
    if missing:
        sys.exit("build: binary wheels do not cover every supported Python and platform:\n  "
                 + "\n  ".join(missing))
    if listed != fetched:
        sys.exit("build: blender_manifest.toml wheels differ from the fetched wheels:\n"
                 f"  missing from the manifest: {sorted(fetched - listed)}\n"
                 f"  listed but not fetched: {sorted(listed - fetched)}")


def uncovered(wheel_paths) -> list[str]:
    """'project: Python X on platform' for each binary project lacking a wheel there."""
    binary = {}
    for path in wheel_paths:
        parts = os.path.basename(path)[:-4].split("-")
        name, (py_tag, _abi, plat) = parts[0], parts[-3:]
        if plat == "any":
            continue
        for tag in plat.split("."):
            binary.setdefault(name, set()).add((py_tag, tag))
    out = []
    for name, have in sorted(binary.items()):
        for py in PYTHONS:
            cp = "cp" + py.replace(".", "")
            for platform, tags in PLATFORMS.items():
                if not any((cp, t) in have for t in tags):
                    out.append(f"{name}: Python {py} ({PYTHONS[py]}) on {platform}")
    return out


# What the zip may hold (an allow-list over what the manifest's exclusions let through): the
# package's own code rooms, their data files by kind, the manifest's wheels and the README.
ALLOWED_FILES = {"__init__.py", "__main__.py", "blender_manifest.toml", "README.md"}
ALLOWED_ROOMS = {"addon": (".py", ".glsl", ".npz"), "operators": (".py",), "nodes": (".py",)}


def unexpected_entries(names, wheels) -> list[str]:
    """The zip entries outside the allow-list (a stray file, a test, a wheel the manifest
    does not list)."""
    listed = {w.removeprefix("./") for w in wheels}
    bad = []
    for name in names:
        if name.endswith("/") or name in ALLOWED_FILES or name in listed:
            continue
        room, _, rest = name.partition("/")
        if not (rest and room in ALLOWED_ROOMS and name.endswith(ALLOWED_ROOMS[room])):
            bad.append(name)
    return bad


def check_zip(zip_path: str):
    import tomllib
    import zipfile
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        wheels = tomllib.load(f).get("wheels", [])
    with zipfile.ZipFile(zip_path) as z:
        bad = unexpected_entries(z.namelist(), wheels)
    if bad:
        os.remove(zip_path)
        sys.exit(f"build: {os.path.basename(zip_path)} would ship what the extension does not need: "
                 f"{', '.join(bad[:10])}")


def build(out_dir: str) -> list[str]:
    check_manifest(fetch_wheels())
    out_dir = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    before = set(glob.glob(os.path.join(out_dir, "*.zip")))
    subprocess.run([sys.executable, blender_ext_tool(), "build", "--source-dir", ROOT,
                    "--output-dir", out_dir], check=True)
    zips = sorted(set(glob.glob(os.path.join(out_dir, "*.zip"))) | before)
    for zip_path in zips:
        check_zip(zip_path)
    return zips


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="dist")
    for z in build(ap.parse_args().out):
        print(z)
