"""bpy-free core of PET/CT Fusion.

Nothing in this package may import ``bpy``: tests import it with numpy alone, and
the Blender layer (``addon/``, ``operators/``, ``nodes/``) stays thin over it.
Optional libraries (pydicom, openvdb) are imported inside the functions that need them.
"""

# The command-line program's name (`python -m petct_fusion`), in its usage and error lines.
PROG = "petct_fusion"
