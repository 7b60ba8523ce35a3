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


def test_the_zip_holds_only_what_the_extension_needs(extension_zip):
    """The build's allow-list: the code rooms (their .py files and data), the manifest's wheels,
    the manifest and the README; no tests, benchmarks, docs, requirements or stray wheels."""
    import sys
    import tomllib
    import zipfile
    from conftest import ROOT
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import build
    with zipfile.ZipFile(extension_zip) as z:
        names = z.namelist()
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as f:
        wheels = tomllib.load(f)["wheels"]
    assert build.unexpected_entries(names, wheels) == []
    assert build.unexpected_entries(["pyflakes-4.1.0-py2.py3-none-any.whl", "tests/conftest.py", "docs/spec.md"],
                                    wheels) == ["pyflakes-4.1.0-py2.py3-none-any.whl", "tests/conftest.py",
                                                "docs/spec.md"]
    assert {"addon/ui/panel.py", "operators/__init__.py", "nodes/groups.py"} <= set(names)
