"""The extension's GLSL, one file per stage, shipped beside this module and read once.

Constants come from the core as defines (the caller's `GPUShaderCreateInfo.define`), so the
numbers every renderer shares are written once. Each source is given to Blender behind a
`#line 1` directive, so the line numbers Blender's console prints for a compile error are the
file's own; the Python error names the files.
"""
import os

import gpu

FOLDER = os.path.dirname(os.path.abspath(__file__))
_sources: dict = {}


def source(name: str) -> str:
    """The text of shaders/NAME (read once per session)."""
    if name not in _sources:
        with open(os.path.join(FOLDER, name), encoding="utf-8") as f:
            _sources[name] = f.read()
    return _sources[name]


def numbered(text: str) -> str:
    """A stage's source whose line 1 is the file's line 1 in the compiler's messages."""
    return "#line 1\n" + text


def create(info, files: dict):
    """gpu.shader.create_from_info(info), the stage sources set from files ({"vertex": name,
    "fragment": name} or {"compute": name}; a (name, text already expanded) pair for a name;
    a list of those for a stage made of several files, each numbered from its line 1); a
    compile error is raised naming the files (Blender's console has the line and the message)."""
    setters = {"vertex": info.vertex_source, "fragment": info.fragment_source, "compute": info.compute_source}
    names = []
    for stage, items in files.items():
        parts = []
        for item in (items if isinstance(items, list) else [items]):
            name, text = item if isinstance(item, tuple) else (item, source(item))
            parts.append(numbered(text))
            names.append(f"addon/render/shaders/{name}")
        setters[stage]("\n".join(parts))
    try:
        return gpu.shader.create_from_info(info)
    except Exception as e:
        raise RuntimeError(f"PET/CT Fusion: {' and '.join(names)} did not compile ({e}); Blender's console shows "
                           f"the file's line and the compiler's message") from None
