"""The session's caches, each a dict with one owner module, all listed here with one clear-all.

What is cached is derived data only (GPU programs and textures, mesh batches, histogram
counts, probe answers, folder listings): the study's properties and its VDB stay the truth,
so clearing any cache at any time costs time, never correctness. A file load clears what
derives from a file's data (clear_file_data); the extension's unregistering clears them all.
The GPU programs are the session's: they derive from the code alone, and a program freed
and built again can take the freed one's address, which Blender's bind then takes for the
program already bound (measured: a projection drawn black after one file load in six).
"""
_caches: dict = {}
_session: set = set()         # caches kept across file loads


def cache(name: str, session: bool = False) -> dict:
    """The cache `name` (created empty on first use); `session`: kept across file loads."""
    if session:
        _session.add(name)
    return _caches.setdefault(name, {})


def clear(prefix: str = ""):
    """Empty every cache whose name starts with `prefix` (all of them by default)."""
    for name, entries in _caches.items():
        if name.startswith(prefix):
            entries.clear()


def clear_all():
    clear("")


def clear_file_data():
    """Empty every cache but the session's (a file load)."""
    for name, entries in _caches.items():
        if name not in _session:
            entries.clear()


def names() -> list[str]:
    return sorted(_caches)
