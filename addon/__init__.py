"""The Blender layer (properties, registration, study scene, CLI) and the bpy-free core/."""
