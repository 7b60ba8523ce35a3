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


def fetch_wheels():
    wheels = os.path.join(ROOT, "wheels")
    os.makedirs(wheels, exist_ok=True)
    subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                    "--no-deps", "--only-binary=:all:", "-d", wheels,
                    "-r", os.path.join(ROOT, "requirements", "wheels.txt")], check=True)


def build(out_dir: str) -> list[str]:
    fetch_wheels()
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
