"""The core imports with numpy alone: bpy (and mathutils) are blocked in a fresh process."""
from conftest import run_python

BLOCK = """
import sys, importlib, pkgutil
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('bpy', 'mathutils', 'gpu', 'bmesh'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
import petct_fusion.addon.core as core
for m in pkgutil.iter_modules(core.__path__):
    importlib.import_module('petct_fusion.addon.core.' + m.name)
import petct_fusion  # the package root must not need bpy either
print('ok')
"""


def test_core_imports_without_bpy():
    proc = run_python(["-c", BLOCK])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().endswith("ok")
