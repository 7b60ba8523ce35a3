"""Sidebar panel (View3D > Sidebar > PET/CT): the study's TF, LUT and fusion settings."""
import bpy


class PETCT_PT_study(bpy.types.Panel):
    """Everything from one place: import, the TF of each modality (presets, histogram),
    fusion, the preview and its clipping, denoising and LH classification, stills and
    animations. Every control is a property of the study object (the single source of truth
    that drivers carry to the node inputs and the preview reads), so edits are undoable and
    keyframes work."""
    bl_label = "PET/CT Fusion"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PET/CT"

    def draw(self, context):
        from .presets_ui import draw_preset_row
        layout = self.layout
        layout.operator("petct.import_study", icon="IMPORT")
        obj = context.active_object
        if obj is None or obj.type != "VOLUME" or not obj.petct.is_study:
            layout.label(text="Select a PET/CT study object")
            return
        props = obj.petct
        col = layout.column(align=True)
        col.prop(props, "fusion_ratio", slider=True)
        col.prop(props, "unit_distance_mm")
        for key, label, mod in (("ct", "CT", props.ct), ("pet", "PET", props.pet)):
            box = layout.box()
            row = box.row()
            row.label(text=f"{label} ({mod.units})")
            row.operator("petct.show_histogram", text="", icon="IMAGE_DATA").modality = key
            draw_preset_row(box, key)
            col = box.column(align=True)
            for name in ("centre", "left_width", "right_width", "alpha_min", "alpha_max"):
                col.prop(mod, name)
            for warning in mod.to_style().spike.warnings():
                box.label(text=warning, icon="ERROR")
            box.prop(mod, "lut")
            row = box.row(align=True)
            row.prop(mod, "window_lo")
            row.prop(mod, "window_hi")
            image = bpy.data.images.get(f"PETCT {label} Histogram")
            if image is not None and image.preview is not None:
                box.template_icon(icon_value=image.preview.icon_id, scale=6.0)
        self.draw_preview(layout, props)
        self.draw_lh(layout, props)
        row = layout.row(align=True)
        row.operator("petct.render_reference", icon="RENDER_STILL")
        row.operator("petct.animate", icon="RENDER_ANIMATION")

    @staticmethod
    def draw_lh(layout, props):
        box = layout.box()
        row = box.row(align=True)
        row.operator("petct.denoise", icon="MOD_SMOOTH")
        row.operator("petct.classify_lh", icon="MOD_EDGESPLIT")
        if not len(props.lh_regions):
            return
        box.prop(props, "lh_enabled")
        row = box.row()
        row.template_list("PETCT_UL_lh_regions", "", props, "lh_regions", props, "lh_active_region", rows=3)
        col = row.column(align=True)
        col.operator("petct.lh_region_add", icon="ADD", text="")
        col.operator("petct.lh_region_remove", icon="REMOVE", text="")
        if 0 <= props.lh_active_region < len(props.lh_regions):
            r = props.lh_regions[props.lh_active_region]
            col = box.column(align=True)
            row = col.row(align=True)
            row.prop(r, "fl_lo")
            row.prop(r, "fl_hi")
            row = col.row(align=True)
            row.prop(r, "fh_lo")
            row.prop(r, "fh_hi")
            row = box.row(align=True)
            row.prop(r, "colour", text="")
            row.prop(r, "opacity", slider=True)
        image = bpy.data.images.get(props.id_data.get("petct_lh_image", ""))
        if image is not None and image.preview is not None:
            box.template_icon(icon_value=image.preview.icon_id, scale=6.0)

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


class PETCT_UL_lh_regions(bpy.types.UIList):
    """One row per LH region: its colour, kind and FL/FH rectangle."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "colour", text="")
        row.label(text=f"{item.kind} FL {item.fl_lo:.0f}..{item.fl_hi:.0f} FH {item.fh_lo:.0f}..{item.fh_hi:.0f}")
        row.prop(item, "opacity", text="", slider=True)


PANEL_CLASSES = (PETCT_UL_lh_regions, PETCT_PT_study)
