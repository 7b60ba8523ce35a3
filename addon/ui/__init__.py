"""What a user touches in Blender: the study's properties, panels, presets, histogram, clip handles."""
