"""The extension's own GPU renderers: the real-time preview and LH tracking, with their GLSL."""
