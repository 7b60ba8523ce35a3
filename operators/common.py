"""What the study operators share."""


class StudyOperator:
    """Poll for operators that act on the active PET/CT study object."""

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "VOLUME" and obj.petct.is_study
