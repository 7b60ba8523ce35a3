"""Sidebar panels (View3D > Sidebar > PET/CT): the study's import, transfer functions,
fusion, preview and clipping, classification, and renders, as collapsible sub-panels in
Blender's convention. Every control is a property of the study object (the single source
of truth that drivers carry to the node inputs and the preview reads), so edits are
undoable and keyframes work."""
import bpy

from ..core import engines as engine_table
from ..core.modality import IMAGES
from ..scene.study import is_study
from ..host import engines
from ..scene import render_settings
from .presets import draw_preset_row
from ..host.bundled import missing_message, missing_modules
from ..render.preview import texture_summary
from ..scene.segmentation import stored_record

CATEGORY = "PET/CT"


def _study(context):
    obj = context.active_object
    return obj if is_study(obj) else None


class PETCT_PT_study(bpy.types.Panel):
    """Import, the studies of the scene, and what the extension needs from this Blender"""
    bl_label = "PET/CT Fusion"
    bl_idname = "PETCT_PT_study"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY

    def draw(self, context):
        layout = self.layout
        missing = missing_modules()
        if missing:
            _alert(layout, context, missing_message(missing))
        _draw_engine_alert(layout, context)
        obj = _study(context)
        if obj is not None and obj.petct.warning:
            _alert(layout, context, obj.petct.warning)
        layout.operator("petct.import_study", text="Import Study", icon="IMPORT")
        if obj is None:
            others = render_settings.studies_of(context.scene)
            if others:   # studies, none of them active: pick one (the panels follow the active object)
                col = layout.column(align=True)
                for other in others:
                    col.operator("petct.select_study", text=other.name, icon="VOLUME_DATA").name = other.name


def wrap(text: str, context, indent_units: float = 3.0) -> list:
    """Words in lines that fit the region (a label does not wrap, Blender cuts it): measured
    with Blender's own font at the UI's scale, less `indent_units` for margins and an icon."""
    import blf
    scale = context.preferences.system.ui_scale
    blf.size(0, context.preferences.ui_styles[0].widget.points * scale)
    room = (context.region.width if context.region else 300) - indent_units * 20 * scale
    lines, line = [], ""
    for word in str(text).split():
        candidate = f"{line} {word}".strip()
        if line and blf.dimensions(0, candidate)[0] > room:
            lines.append(line)
            line = word
        else:
            line = candidate
    return lines + ([line] if line else [])


def labels(layout, context, text: str, icon: str = "NONE"):
    """A long text as wrapped labels (the icon on the first line only)."""
    col = layout.column(align=True)
    for n, line in enumerate(wrap(text, context)):
        col.label(text=line, icon=icon if n == 0 else ("BLANK1" if icon != "NONE" else "NONE"))
    return col


def _alert(layout, context, text: str):
    """A message in the panel's alert colour, wrapped, an error icon on its first line."""
    col = labels(layout, context, text, icon="ERROR")
    col.alert = True
    return col


def _draw_engine_alert(layout, context):
    """The scene renders its studies with a Cycles that renders no volume grids: say so first,
    with the one-click way out. Drawing never probes: an unknown answer asks for a probe on a
    timer, and the panel is redrawn when it is known."""
    scene = context.scene
    if scene.render.engine != "CYCLES" or not render_settings.studies_of(scene):
        return
    known = engines.known_to_render_volumes("cycles")
    if known is None:
        engines.probe_later("cycles")
    elif not known:
        col = _alert(layout, context, "Cycles in this Blender renders no volumes: the study renders black")
        col.operator("petct.use_eevee", icon="SHADING_RENDERED")


class _StudySubPanel:
    """A sub-panel of the active study (bl_options DEFAULT_CLOSED where the task is rarer)."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY
    bl_parent_id = "PETCT_PT_study"

    @classmethod
    def poll(cls, context):
        return _study(context) is not None


def _draw_modality(layout, context, obj, key: str):
    """A modality's look as a user reaches for it: its preset, its lookup table and window,
    the histogram; the raw spike parameters are in its Advanced sub-panel."""
    mod = getattr(obj.petct, key)
    row = layout.row(align=True)
    draw_preset_row(row, key)
    row.operator("petct.show_histogram", text="", icon="IMAGE_DATA").modality = key
    for warning in mod.to_style().spike.warnings():
        _alert(layout, context, warning)
    col = layout.column(align=True)
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(mod, "lut", text="Colours")
    col.prop(mod, "window_lo", text="Window Low")
    col.prop(mod, "window_hi", text="High")
    _draw_image(layout, bpy.data.images.get(f"PETCT {key.upper()} Histogram"))


def _draw_spike(layout, obj, key: str):
    mod = getattr(obj.petct, key)
    col = layout.column(align=True)
    col.use_property_split = True
    col.use_property_decorate = False
    for name in ("centre", "left_width", "right_width", "alpha_min", "alpha_max"):
        col.prop(mod, name)


def _draw_image(layout, image):
    """An image (histogram, LH histogram) in the panel, through its preview icon."""
    if image is None:
        return
    preview = image.preview_ensure() if hasattr(image, "preview_ensure") else image.preview
    if preview is not None:
        layout.template_icon(icon_value=preview.icon_id, scale=6.0)


def _has(key: str):
    """A poll: the active study holds that modality's grid (sub-panels only for what it has)."""
    def poll(cls, context):
        obj = _study(context)
        return obj is not None and obj.petct.has(key)
    return classmethod(poll)


def _modality_panels(m):
    """The sub-panel of one image modality (core/modality.py), its label with its units, and
    its Advanced sub-panel (closed) with the spike's parameters; only for a study that has it."""
    def draw_header(self, context):
        units = getattr(_study(context).petct, m.key).units
        self.layout.label(text=f"{m.label} ({units})" if units else m.label)

    def draw(self, context):
        _draw_modality(self.layout, context, _study(context), m.key)

    def draw_advanced(self, context):
        _draw_spike(self.layout, _study(context), m.key)
    name = f"PETCT_PT_{m.key}"
    main = type(name, (_StudySubPanel, bpy.types.Panel), {
        "bl_label": "", "bl_idname": name, "poll": _has(m.key), "draw_header": draw_header, "draw": draw})
    advanced = type(f"{name}_advanced", (_StudySubPanel, bpy.types.Panel), {
        "bl_label": "Spike", "bl_idname": f"{name}_advanced", "bl_parent_id": name,
        "bl_options": {"DEFAULT_CLOSED"}, "poll": _has(m.key), "draw": draw_advanced})
    return main, advanced


class PETCT_PT_render(_StudySubPanel, bpy.types.Panel):
    """The main task first: a picture or a film of the study."""
    bl_label = "Render"
    bl_idname = "PETCT_PT_render"

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.operator("petct.render_reference", text="Reference", icon="RENDER_STILL")
        row.operator("petct.animate", text="Animation", icon="RENDER_ANIMATION")
        layout.operator("petct.frame_camera", text="Frame Camera", icon="CAMERA_DATA")
        layout.prop(context.scene, "petct_render_from_data", text="Settings from Study")


MODALITY_PANELS = tuple(p for m in IMAGES for p in _modality_panels(m))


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
        self.layout.prop(props, "projection")
        engine = engines.of_scene(context.scene)
        if props.projection != "composite" and engine is not None:
            labels(self.layout, context, f"{engine_table.get(engine).label} composites only: the "
                   f"{props.projection} shows in the viewport and in Render Reference", icon="INFO")


class PETCT_PT_preview(_StudySubPanel, bpy.types.Panel):
    bl_label = "Viewport and Clipping"
    bl_idname = "PETCT_PT_preview"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout, props = self.layout, _study(context).petct
        row = layout.row(align=True)
        row.prop(props, "preview_enabled", text="Preview")
        row.prop(props, "preview_quality", text="")
        row = layout.row(align=True)
        row.prop(props, "preview_bits", text="")
        row.prop(props, "preview_preintegrated", text="Pre-integrate", toggle=True)
        row = layout.row(align=True)
        for view in ("axial", "coronal", "sagittal"):
            row.operator("petct.orthogonal_view", text=view.title()).view = view
        layout.prop(props, "clip_handles", text="Clip Handles in Viewport", icon="ARROW_LEFTRIGHT")
        col = layout.column(align=True)
        col.prop(props, "clip_min", text="Clip Min")
        col.prop(props, "clip_max", text="Clip Max")
        layout.prop(props, "use_clip_plane")
        if props.use_clip_plane:
            layout.prop(props, "clip_plane_normal", text="")
            layout.prop(props, "clip_plane_offset", slider=True)
        layout.operator("petct.clear_clip", icon="X")
        summary = texture_summary(_study(context))
        if summary:
            for part in summary.split("; "):
                labels(layout, context, part)


class PETCT_PT_classification(_StudySubPanel, bpy.types.Panel):
    bl_label = "Classification"
    bl_idname = "PETCT_PT_classification"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout, props = self.layout, _study(context).petct
        row = layout.row(align=True)
        row.operator("petct.denoise", text="Denoise", icon="MOD_SMOOTH")
        row.operator("petct.classify_lh", text="Classify", icon="MOD_EDGESPLIT")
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
    add("HU mean (range)", ("hu_mean", "hu_min", "hu_max"), "{:.0f} ({:.0f}..{:.0f})")
    add("Volume", ("volume_ml",), "{:.2f} ml")
    return rows


class PETCT_PT_segments(_StudySubPanel, bpy.types.Panel):
    bl_label = "Segments"
    bl_idname = "PETCT_PT_segments"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout, props = self.layout, _study(context).petct
        row = layout.row(align=True)
        row.operator("petct.add_segmentation", text="Add", icon="ADD")
        row.operator("petct.add_sphere_voi", text="Sphere", icon="SPHERE")
        row.operator("petct.probe", text="Probe", icon="EYEDROPPER")
        if not len(props.segments):
            labels(layout, context, "No segments yet: add an RTSTRUCT, SEG or label map, or a sphere at the 3D cursor")
            return
        item = _list_with_buttons(layout, props, "segments", "PETCT_UL_segments", "active_segment",
                                  (("petct.remove_segment", "REMOVE"),))
        if item is None:
            return
        _colour_and_opacity(layout, item)
        layout.label(text=f"{item.source}, {item.volume_ml:.2f} ml")
        col = layout.column(align=True)
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(props, "mtv_suv", text="MTV SUV")
        col.prop(props, "mtv_percent", text="MTV %max")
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
        # What the numbers rest on: the SUV factor, its rule, the VOI rules.
        col = layout.column(align=True)
        factor = record.get("suv_factor")
        col.label(text=f"SUV factor: {factor:.6g}" if isinstance(factor, (int, float)) else "SUV factor: as stored",
                  icon="INFO")
        labels(col, context, str(record.get("suv_rule", "")))
        labels(col, context, str(record.get("rules", "")))


class PETCT_UL_segments(bpy.types.UIList):
    """One row per segment: shown or hidden, its colour and name."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "show", text="", icon="HIDE_OFF" if item.show else "HIDE_ON", emboss=False)
        row.prop(item, "colour", text="")
        row.label(text=item.name)


class PETCT_UL_lh_regions(bpy.types.UIList):
    """One row per LH region: its colour, kind and FL/FH rectangle."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0):
        row = layout.row(align=True)
        row.prop(item, "colour", text="")
        row.label(text=f"{item.kind} FL {item.fl_lo:.0f}..{item.fl_hi:.0f} FH {item.fh_lo:.0f}..{item.fh_hi:.0f}")
        row.prop(item, "opacity", text="", slider=True)


# Registration order is the order on screen: the main task (Render) right below the study,
# then its look (each modality, the fusion), then the viewport, segments and classification.
PANEL_CLASSES = (PETCT_UL_lh_regions, PETCT_UL_segments, PETCT_PT_study, PETCT_PT_render, *MODALITY_PANELS,
                 PETCT_PT_fusion, PETCT_PT_preview, PETCT_PT_segments, PETCT_PT_classification)
