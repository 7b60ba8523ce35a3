"""Shader node groups and the study material, built in code (no .blend assets)."""
