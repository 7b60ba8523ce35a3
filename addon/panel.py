"""Sidebar panel (View3D > Sidebar > PET/CT): the study's TF, LUT and fusion settings."""
import bpy


class PETCT_PT_study(bpy.types.Panel):
    bl_label = "PET/CT Fusion"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PET/CT"

    def draw(self, context):
        layout = self.layout
        layout.operator("petct.import_study", icon="IMPORT")
        obj = context.active_object
        if obj is None or obj.type != "VOLUME" or not obj.petct.is_study:
            layout.label(text="Select a PET/CT study object")
            return
        props = obj.petct
        layout.prop(props, "fusion_ratio", slider=True)
        layout.prop(props, "unit_distance_mm")
        for label, mod in (("CT", props.ct), ("PET", props.pet)):
            box = layout.box()
            box.label(text=f"{label} ({mod.units})")
            col = box.column(align=True)
            for name in ("centre", "left_width", "right_width", "alpha_min", "alpha_max"):
                col.prop(mod, name)
            for warning in mod.to_style().spike.warnings():
                box.label(text=warning, icon="ERROR")
            box.prop(mod, "lut")
            row = box.row(align=True)
            row.prop(mod, "window_lo")
            row.prop(mod, "window_hi")
        layout.operator("petct.render_reference", icon="RENDER_STILL")


PANEL_CLASSES = (PETCT_PT_study,)
