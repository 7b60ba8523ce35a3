"""Sidebar panels (View3D > Sidebar > PET/CT): the study's import, transfer functions,
fusion, preview and clipping, classification, and renders, as collapsible sub-panels in
Blender's convention. Every control is a property of the study object (the single source
of truth that drivers carry to the node inputs and the preview reads), so edits are
undoable and keyframes work."""
import bpy

from .core.modality import IMAGES

CATEGORY = "PET/CT"


def _study(context):
    from .study import is_study
    obj = context.active_object
    return obj if is_study(obj) else None


class PETCT_PT_study(bpy.types.Panel):
    """Import, and what the extension needs from this Blender"""
    bl_label = "PET/CT Fusion"
    bl_idname = "PETCT_PT_study"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY

    def draw(self, context):
        from .bundled import missing_message, missing_modules
        layout = self.layout
        missing = missing_modules()
        if missing:
            _alert(layout, missing_message(missing))
        _draw_engine_alert(layout, context.scene)
        layout.operator("petct.import_study", icon="IMPORT")
        obj = _study(context)
        if obj is None:
            layout.label(text="Select a PET/CT study object")
            return
        props = obj.petct
        if props.warning:
            _alert(layout, props.warning)
        col = layout.column(align=True)
        for m in IMAGES:
            mod = getattr(props, m.key)
            if mod.units:
                col.label(text=f"{m.label}: {mod.units}", icon="INFO")


def _wrap(text: str, width: int) -> list:
    """Words in lines of at most `width` characters (a panel label does not wrap)."""
    import textwrap
    return textwrap.wrap(text, width)


def _alert(layout, text: str, width: int = 40):
    """A message in the panel's alert colour, wrapped, an error icon on its first line."""
    col = layout.column(align=True)
    col.alert = True
    for n, line in enumerate(_wrap(text, width)):
        col.label(text=line, icon="ERROR" if n == 0 else "BLANK1")
    return col


def _draw_engine_alert(layout, scene):
    """The scene renders its studies with a Cycles that renders no volume grids: say so first,
    with the one-click way out. Drawing never probes: an unknown answer asks for a probe on a
    timer, and the panel is redrawn when it is known."""
    from . import engines, scene_render
    if scene.render.engine != "CYCLES" or not scene_render.studies_of(scene):
        return
    known = engines.known_to_render_volumes("cycles")
    if known is None:
        engines.probe_later("cycles")
    elif not known:
        col = _alert(layout, "Cycles in this Blender renders no volumes: the study renders black")
        col.operator("petct.use_eevee", icon="SHADING_RENDERED")


class _StudySubPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY
    bl_parent_id = "PETCT_PT_study"

    @classmethod
    def poll(cls, context):
        return _study(context) is not None


def _draw_modality(layout, obj, key: str):
    from .presets_ui import draw_preset_row
    mod = getattr(obj.petct, key)
    row = layout.row()
    row.label(text=f"Units: {mod.units or '?'}")
    row.operator("petct.show_histogram", text="", icon="IMAGE_DATA").modality = key
    draw_preset_row(layout, key)
    col = layout.column(align=True)
    col.use_property_split = True
    col.use_property_decorate = False
    for name in ("centre", "left_width", "right_width", "alpha_min", "alpha_max"):
        col.prop(mod, name)
    for warning in mod.to_style().spike.warnings():
        layout.label(text=warning, icon="ERROR")
    col = layout.column(align=True)
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(mod, "lut", text="Lookup Table")
    col.prop(mod, "window_lo", text="Window Low")
    col.prop(mod, "window_hi", text="High")
    _draw_image(layout, bpy.data.images.get(f"PETCT {key.upper()} Histogram"))


def _draw_image(layout, image):
    """An image (histogram, LH histogram) in the panel, through its preview icon."""
    if image is None:
        return
    preview = image.preview_ensure() if hasattr(image, "preview_ensure") else image.preview
    if preview is not None:
        layout.template_icon(icon_value=preview.icon_id, scale=6.0)


def _modality_panel(m):
    """The sub-panel of one image modality (core/modality.py): its TF, LUT and window. The
    MR's shows only for a study that has an MR grid."""
    def poll(cls, context):
        obj = _study(context)
        return obj is not None and (m.key != "mr" or obj.petct.has_mr())

    def draw(self, context):
        _draw_modality(self.layout, _study(context), m.key)
    name = f"PETCT_PT_{m.key}"
    return type(name, (_StudySubPanel, bpy.types.Panel), {
        "bl_label": m.label, "bl_idname": name, "poll": classmethod(poll), "draw": draw})


MODALITY_PANELS = tuple(_modality_panel(m) for m in IMAGES)


class PETCT_PT_fusion(_StudySubPanel, bpy.types.Panel):
    bl_label = "Fusion"
    bl_idname = "PETCT_PT_fusion"

    def draw(self, context):
        props = _study(context).petct
        col = self.layout.column(align=True)
        col.prop(props, "fusion_ratio", slider=True)
        if props.has_mr():
            col.prop(props, "mr_weight", slider=True)
        col.prop(props, "unit_distance_mm")


class PETCT_PT_preview(_StudySubPanel, bpy.types.Panel):
    bl_label = "Preview and Clipping"
    bl_idname = "PETCT_PT_preview"

    def draw(self, context):
        layout, props = self.layout, _study(context).petct
        layout.prop(props, "preview_enabled")
        row = layout.row(align=True)
        row.prop(props, "preview_quality", text="")
        row.prop(props, "preview_bits", text="")
        layout.prop(props, "preview_preintegrated")
        col = layout.column(align=True)
        col.prop(props, "clip_min")
        col.prop(props, "clip_max")
        layout.prop(props, "use_clip_plane")
        if props.use_clip_plane:
            layout.prop(props, "clip_plane_normal")
            layout.prop(props, "clip_plane_offset", slider=True)
        row = layout.row(align=True)
        for view in ("axial", "coronal", "sagittal"):
            row.operator("petct.orthogonal_view", text=view.title()).view = view
        layout.operator("petct.clear_clip", icon="X")
        from .preview import last_frame, texture_summary
        summary = texture_summary(_study(context))
        if summary:
            for n, line in enumerate(summary.split("; ")):
                layout.label(text=line, icon="INFO" if n else "NONE")
        frame = last_frame()
        if frame:
            layout.label(text=f"Last frame: {frame['quality']}, {frame['planes']} planes, "
                              f"{frame['size'][0]}x{frame['size'][1]}, {1000 * frame['seconds']:.0f} ms")


class PETCT_PT_classification(_StudySubPanel, bpy.types.Panel):
    bl_label = "Classification"
    bl_idname = "PETCT_PT_classification"

    def draw(self, context):
        layout, props = self.layout, _study(context).petct
        _operator_row(layout, (("petct.denoise", "MOD_SMOOTH"), ("petct.classify_lh", "MOD_EDGESPLIT")))
        if not len(props.lh_regions):
            return
        layout.prop(props, "lh_enabled")
        r = _list_with_buttons(layout, props, "lh_regions", "PETCT_UL_lh_regions", "lh_active_region",
                               (("petct.lh_region_add", "ADD"), ("petct.lh_region_remove", "REMOVE")))
        if r is not None:
            col = layout.column(align=True)
            for lo, hi in (("fl_lo", "fl_hi"), ("fh_lo", "fh_hi")):
                row = col.row(align=True)
                row.prop(r, lo)
                row.prop(r, hi)
            _colour_and_opacity(layout, r)
        _draw_image(layout, props.lh_image)


def _operator_row(layout, buttons):
    """Operator buttons side by side: (operator, icon) pairs."""
    row = layout.row(align=True)
    for idname, icon in buttons:
        row.operator(idname, icon=icon)


def _list_with_buttons(layout, props, collection: str, ui_list: str, active: str, buttons):
    """A UI list of props.<collection> with its icon buttons ((operator, icon) pairs)
    beside it; returns the active item, or None."""
    row = layout.row()
    row.template_list(ui_list, "", props, collection, props, active, rows=3)
    col = row.column(align=True)
    for idname, icon in buttons:
        col.operator(idname, icon=icon, text="")
    items, index = getattr(props, collection), getattr(props, active)
    return items[index] if 0 <= index < len(items) else None


def _colour_and_opacity(layout, item):
    row = layout.row(align=True)
    row.prop(item, "colour", text="")
    row.prop(item, "opacity", slider=True)


def _measure_lines(r: dict) -> list:
    """A segment's measurement record (core/voi.py) as (label, value) rows for the panel."""
    rows = []

    def add(label, keys, fmt):
        if all(k in r for k in keys):
            rows.append((label, fmt.format(*(r[k] for k in keys))))
    add("SUVmax", ("suv_max",), "{:.2f}")
    add("SUVpeak (1 cm³)", ("suv_peak",), "{:.2f}")
    add("SUVmean ± SD", ("suv_mean", "suv_sd"), "{:.2f} ± {:.2f}")
    for kind in ("abs", "rel"):
        if f"mtv_{kind}_ml" in r:
            add(f"MTV ≥ SUV {r[f'mtv_{kind}_threshold_suv']:.2f}", (f"mtv_{kind}_ml",), "{:.2f} ml")
            add(f"TLG ({kind})", (f"tlg_{kind}",), "{:.1f}")
    add("HU mean (min..max)", ("hu_mean", "hu_min", "hu_max"), "{:.0f} ({:.0f}..{:.0f})")
    add("Volume", ("volume_ml",), "{:.2f} ml")
    return rows


class PETCT_PT_segments(_StudySubPanel, bpy.types.Panel):
    bl_label = "Segments and Measurements"
    bl_idname = "PETCT_PT_segments"

    def draw(self, context):
        from .segmentation import stored_record
        layout, props = self.layout, _study(context).petct
        _operator_row(layout, (("petct.add_segmentation", "ADD"), ("petct.probe", "EYEDROPPER")))
        layout.operator("petct.add_sphere_voi", icon="SPHERE")
        if not len(props.segments):
            layout.label(text="No segments: add an RTSTRUCT, SEG or label map")
            return
        item = _list_with_buttons(layout, props, "segments", "PETCT_UL_segments", "active_segment",
                                  (("petct.remove_segment", "REMOVE"),))
        if item is None:
            return
        _colour_and_opacity(layout, item)
        layout.label(text=f"{item.source}, {item.volume_ml:.2f} ml")
        col = layout.column(align=True)
        col.use_property_split = True
        col.prop(props, "mtv_suv")
        col.prop(props, "mtv_percent")
        layout.operator("petct.measure_segments", icon="FILE_REFRESH")
        record = stored_record(item)
        if not record:
            return
        box = layout.box()
        col = box.column(align=True)
        for label, value in _measure_lines(record):
            split = col.split(factor=0.55, align=True)
            split.label(text=label)
            split.label(text=value)
        if record.get("pet_note"):
            box.label(text=record["pet_note"], icon="INFO")
        # What the numbers rest on (issue 16, item 5): the SUV factor, its rule, the VOI rules.
        col = layout.column(align=True)
        factor = record.get("suv_factor")
        col.label(text=f"SUV factor: {factor:.6g}" if isinstance(factor, (int, float)) else "SUV factor: as stored",
                  icon="INFO")
        for line in _wrap(str(record.get("suv_rule", "")), 44) + _wrap(str(record.get("rules", "")), 44):
            col.label(text=line)


class PETCT_UL_segments(bpy.types.UIList):
    """One row per segment: shown or hidden, its colour and name."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "show", text="", icon="HIDE_OFF" if item.show else "HIDE_ON", emboss=False)
        row.prop(item, "colour", text="")
        row.label(text=item.name)


class PETCT_PT_render(_StudySubPanel, bpy.types.Panel):
    bl_label = "Render and Animate"
    bl_idname = "PETCT_PT_render"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.operator("petct.render_reference", icon="RENDER_STILL")
        row.operator("petct.animate", icon="RENDER_ANIMATION")
        layout.operator("petct.frame_camera", icon="CAMERA_DATA")
        layout.prop(context.scene, "petct_render_from_data")


class PETCT_UL_lh_regions(bpy.types.UIList):
    """One row per LH region: its colour, kind and FL/FH rectangle."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "colour", text="")
        row.label(text=f"{item.kind} FL {item.fl_lo:.0f}..{item.fl_hi:.0f} FH {item.fh_lo:.0f}..{item.fh_hi:.0f}")
        row.prop(item, "opacity", text="", slider=True)


PANEL_CLASSES = (PETCT_UL_lh_regions, PETCT_UL_segments, PETCT_PT_study, *MODALITY_PANELS,
                 PETCT_PT_fusion, PETCT_PT_preview, PETCT_PT_classification, PETCT_PT_segments,
                 PETCT_PT_render)
