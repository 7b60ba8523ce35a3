"""Operators: thin wrappers over addon/commands/ with reports instead of exceptions."""
from .animate import PETCT_OT_animate
from .classify import PETCT_OT_classify_lh, PETCT_OT_lh_region_add, PETCT_OT_lh_region_remove
from .denoise import PETCT_OT_denoise
from .import_study import PETCT_FH_import, PETCT_OT_import_study
from .preview_views import PETCT_OT_clear_clip, PETCT_OT_orthogonal_view
from .render_still import PETCT_OT_render_reference
from .scene_setup import SCENE_OPERATORS
from .segments import SEGMENT_OPERATORS

OPERATOR_CLASSES = (PETCT_OT_import_study, PETCT_OT_render_reference, PETCT_OT_orthogonal_view,
                    PETCT_OT_clear_clip, PETCT_OT_classify_lh, PETCT_OT_lh_region_add,
                    PETCT_OT_lh_region_remove, PETCT_OT_denoise, PETCT_OT_animate, PETCT_FH_import,
                    *SEGMENT_OPERATORS, *SCENE_OPERATORS)
