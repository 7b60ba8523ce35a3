"""``python -m petct_fusion <command>``: the same commands as ``blender -b -c petct``."""
import sys


def _main() -> int:
    from .addon.cli import main
    argv = sys.argv[1:]
    if not argv or argv[0] in ("-h", "--help") or "--help" in argv or "-h" in argv:
        return main(argv)  # help needs no Blender
    from .addon.cli import stdout_to_stderr
    with stdout_to_stderr():   # Blender's start-up lines (GPU backend warnings) are not the record
        import bpy  # noqa: F401 - the bpy module starts Blender in this process
        from . import register, is_registered
        if not is_registered():
            register()
    return main(argv)


if __name__ == "__main__":
    sys.exit(_main())
