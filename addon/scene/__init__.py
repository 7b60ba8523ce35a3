"""The study as Blender data: the Volume object, its VDB files, segments, and the engines' settings from the data."""
