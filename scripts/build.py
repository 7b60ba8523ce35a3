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


PYTHONS = ("3.11", "3.13")  # Blender 4.5 LTS and 5.x: requirements/wheels-cp311.txt, -cp313.txt
# linux-x64, windows-x64, macos-arm64; each with the tags its wheels may carry, newest last.
PLATFORMS = (("manylinux_2_17_x86_64", "manylinux_2_28_x86_64"), ("win_amd64",),
             ("macosx_11_0_arm64", "macosx_14_0_arm64"))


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
        for tags in PLATFORMS:
            extra = ["--python-version", py]
            for tag in tags:
                extra += ["--platform", tag]
            if not _pip_download(wheels, req, extra, check=False):
                sys.exit(f"build: no wheel in {os.path.basename(req)} for Python {py} on {tags}")
    return {f"./wheels/{f}" for f in os.listdir(wheels) if f.endswith(".whl")}


def check_manifest(fetched: set[str]):
    """The manifest must list exactly the wheels fetched: nothing missing, nothing stale."""
    import tomllib
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        listed = set(tomllib.load(f).get("wheels", []))
    if listed != fetched:
        sys.exit("build: blender_manifest.toml wheels differ from the fetched wheels:\n"
                 f"  missing from the manifest: {sorted(fetched - listed)}\n"
                 f"  listed but not fetched: {sorted(listed - fetched)}")


def build(out_dir: str) -> list[str]:
    check_manifest(fetch_wheels())
    out_dir = os.path.abspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    before = set(glob.glob(os.path.join(out_dir, "*.zip")))
    subprocess.run([sys.executable, blender_ext_tool(), "build", "--source-dir", ROOT,
                    "--output-dir", out_dir], check=True)
    zips = sorted(set(glob.glob(os.path.join(out_dir, "*.zip"))) | before)
    return zips


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="dist")
    for z in build(ap.parse_args().out):
        print(z)
