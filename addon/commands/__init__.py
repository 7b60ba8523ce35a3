"""The commands behind the CLI and the operators, by job: import (`importing`), render and the
demo (`rendering`), classify and denoise (`classifying`), read a study (`reading`: segments,
measurements, the probe), and writing results (`outputs`).

Each takes plain arguments, raises InputError for what the user must fix, and returns a dict
that the CLI prints and the demo turns into its JSON record (SPEC 8). This package's names are
the commands' public surface; each is defined once, in its job's module.
"""
from .classifying import (  # noqa: F401
    DENOISED_SUFFIX,
    apply_classification,
    apply_denoised,
    classify_grids,
    classify_object,
    classify_study,
    denoise_grid,
    denoise_object,
    denoise_study,
    imageio_write_histogram,
    lh_input_grid,
    lh_source_grid,
    set_lh_regions,
)
from .importing import (  # noqa: F401
    Source,
    _scaled,
    add_study,
    build_study,
    clear_scene,
    folder_sources,
    frame_mismatch,
    import_folder,
    import_sources,
    import_steps,
    import_study,
    open_blend,
    sources_of,
    write_phantom_dicom,
)
from .outputs import IMAGE_SUFFIXES, check_study_outputs, study_inputs, write_image  # noqa: F401
from .reading import STATS_SUFFIXES, probe_file, segment_study, stats_file, write_stats  # noqa: F401
from .rendering import (  # noqa: F401
    DEMO_ENGINES,
    DEMO_MIN_SPACING_MM,
    PREVIEW_QUALITIES,
    check_not_empty,
    demo,
    render_file,
    render_frame,
    render_image,
)
