"""Platform glue: what this Blender has (bundled modules, engines), where reports go, the session's caches."""
