"""The session's caches, each a dict with one owner module, all listed here with one clear-all.

What is cached is derived data only (GPU programs and textures, mesh batches, histogram
counts, probe answers, folder listings): the study's properties and its VDB stay the truth,
so clearing any cache at any time costs time, never correctness. A file load or the
extension's unregistering clears them all.
"""
_caches: dict = {}


def cache(name: str) -> dict:
    """The cache `name` (created empty on first use)."""
    return _caches.setdefault(name, {})


def clear(prefix: str = ""):
    """Empty every cache whose name starts with `prefix` (all of them by default)."""
    for name, entries in _caches.items():
        if name.startswith(prefix):
            entries.clear()


def clear_all():
    clear("")


def names() -> list[str]:
    return sorted(_caches)
