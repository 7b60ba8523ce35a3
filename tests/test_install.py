"""Build the extension zip and install it with Blender's own machinery into a clean profile."""
import os

from conftest import run_python

CHECK = r"""
import sys, bpy
zip_path = sys.argv[1]
mod = "bl_ext.user_default.petct_fusion"
def snapshot():
    handlers = {n: len(getattr(bpy.app.handlers, n)) for n in dir(bpy.app.handlers)
                if not n.startswith("_") and isinstance(getattr(bpy.app.handlers, n), list)}
    types = sorted(n for n in dir(bpy.types) if "PETCT" in n.upper())
    return handlers, types, hasattr(bpy.types.Object, "petct")
base = snapshot()
assert base[1] == [] and not base[2], base
res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                               enable_on_install=True)
assert res == {"FINISHED"}, res
assert mod in bpy.context.preferences.addons
enabled = snapshot()
assert enabled[2] and enabled[1], "classes not registered"
for _ in range(2):
    assert bpy.ops.preferences.addon_disable(module=mod) == {"FINISHED"}
    assert snapshot() == base, ("left behind", snapshot(), base)
    assert bpy.ops.preferences.addon_enable(module=mod) == {"FINISHED"}
    assert snapshot() == enabled
print("INSTALL-OK")
"""


def test_built_zip_installs_enables_and_disables_cleanly(tmp_path, extension_zip):
    zips = [extension_zip]
    profile = tmp_path / "profile"
    profile.mkdir()
    script = tmp_path / "check.py"
    script.write_text(CHECK)
    proc = run_python([str(script), zips[0]], env={"BLENDER_USER_RESOURCES": str(profile)})
    assert "INSTALL-OK" in proc.stdout, proc.stdout + proc.stderr
    assert os.path.isdir(profile / "extensions" / "user_default" / "petct_fusion")
