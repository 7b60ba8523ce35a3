"""bpy-free core of PET/CT Fusion.

Nothing in this package may import ``bpy``: tests import it with numpy alone, and
the Blender layer (``addon/``, ``operators/``, ``nodes/``) stays thin over it.
Optional libraries (pydicom, openvdb) are imported inside the functions that need them.
"""
