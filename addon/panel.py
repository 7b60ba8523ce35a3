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
        self.draw_preview(layout, props)
        row = layout.row(align=True)
        row.operator("petct.classify_lh", icon="MOD_EDGESPLIT")
        layout.operator("petct.render_reference", icon="RENDER_STILL")

    @staticmethod
    def draw_preview(layout, props):
        box = layout.box()
        box.prop(props, "preview_enabled")
        row = box.row(align=True)
        row.prop(props, "preview_quality", text="")
        row.prop(props, "preview_bits", text="")
        box.prop(props, "preview_preintegrated")
        col = box.column(align=True)
        col.prop(props, "clip_min")
        col.prop(props, "clip_max")
        box.prop(props, "use_clip_plane")
        if props.use_clip_plane:
            box.prop(props, "clip_plane_normal")
            box.prop(props, "clip_plane_offset", slider=True)
        row = box.row(align=True)
        for view in ("axial", "coronal", "sagittal"):
            row.operator("petct.orthogonal_view", text=view.title()).view = view
        box.operator("petct.clear_clip", icon="X")


PANEL_CLASSES = (PETCT_PT_study,)
