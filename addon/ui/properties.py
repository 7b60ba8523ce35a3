"""The study's property groups: the single source of truth for TF, LUT and fusion.

Node inputs follow these through drivers (nodes/material.py); the reference renderer
reads them through ``fusion_params``.
"""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, IntVectorProperty, PointerProperty, StringProperty)

from ..core.modality import IMAGES, enum_items
from ..core.transfer import LUTS, MAX_LH_REGIONS, PROJECTIONS, FusionParams, LHRegionTF, ModalityStyle, SpikeTF
from ..scene.study import sync_viewport_display
from ..scene.segmentation import sync_segment

LUT_ITEMS = [(name, name.replace("_", " ").title(), f"{name} lookup table") for name in LUTS]


def _driven_changed(self, context):
    """Tag the study object: the material's drivers read these properties, and a change
    from a script (not only from the UI) must reach the evaluated node inputs."""
    obj = self.id_data
    if obj is not None:
        obj.update_tag()
        if isinstance(self, PETCT_ModalityProps):   # its path is "petct.ct", "petct.pet" or "petct.mr"
            from .histogram import redraw_if_shown
            redraw_if_shown(obj, self.path_from_id().rsplit(".", 1)[-1])


def _lut_changed(self, context):
    obj = self.id_data
    if obj is not None and getattr(obj, "petct", None) and obj.petct.is_study:
        from ...nodes.material import rebuild_luts
        rebuild_luts(obj)
        obj.update_tag()


def _clip_changed(self, context):
    """A cut set on a study whose material left the Clip group out (nothing was cut)
    brings the group in."""
    obj = self.id_data
    if obj is not None and getattr(obj, "petct", None) and obj.petct.is_study:
        from ...nodes.material import sync_clip
        sync_clip(obj)


def _preview_toggled(self, context):
    sync_viewport_display(self.id_data)


class PETCT_ModalityProps(bpy.types.PropertyGroup):
    centre: FloatProperty(update=_driven_changed, name="Centre", description="Spike centre (HU for CT, SUVbw for PET, signal for MR)")
    left_width: FloatProperty(update=_driven_changed, name="Left Width", min=0.0, default=100.0,
                              description="Width of the spike below its centre")
    right_width: FloatProperty(update=_driven_changed, name="Right Width", min=0.0, default=100.0,
                               description="Width of the spike above its centre")
    alpha_min: FloatProperty(update=_driven_changed, name="Alpha Min", min=0.0, max=1.0, default=0.0,
                             description="Opacity (per unit distance) away from the spike")
    alpha_max: FloatProperty(update=_driven_changed, name="Alpha Max", min=0.0, max=1.0, default=0.1,
                             description="Opacity (per unit distance) at the spike centre")
    lut: EnumProperty(name="Lookup Table", items=LUT_ITEMS, default="grayscale", update=_lut_changed)
    window_lo: FloatProperty(update=_driven_changed, name="Window Low", default=0.0)
    window_hi: FloatProperty(update=_driven_changed, name="Window High", default=1.0)
    empty_below: FloatProperty(update=_driven_changed, name="Empty Below", default=-1e30,
                               description="Values below this are empty space (set at import)")
    units: StringProperty(name="Units", default="")

    def to_style(self) -> ModalityStyle:
        spike = SpikeTF(self.centre, self.left_width, self.right_width, self.alpha_min, self.alpha_max)
        return ModalityStyle(spike, self.lut, self.window_lo, self.window_hi)

    def set_style(self, style: ModalityStyle):
        s = style.spike
        self.centre, self.left_width, self.right_width = s.centre, s.left_width, s.right_width
        self.alpha_min, self.alpha_max = s.alpha_min, s.alpha_max
        self.lut, self.window_lo, self.window_hi = style.lut, style.window_lo, style.window_hi


class PETCT_LHRegionProps(bpy.types.PropertyGroup):
    """One rectangle of the 2D (FL, FH) transfer function proposed by classify_lh."""
    kind: StringProperty(name="Kind", default="boundary", description="material (diagonal) or boundary")
    fl_lo: FloatProperty(update=_driven_changed, name="FL Low", description="Lowest FL (the lower material's value) inside")
    fl_hi: FloatProperty(update=_driven_changed, name="FL High")
    fh_lo: FloatProperty(update=_driven_changed, name="FH Low", description="Lowest FH (the higher material's value) inside")
    fh_hi: FloatProperty(update=_driven_changed, name="FH High")
    colour: FloatVectorProperty(update=_driven_changed, name="Colour", size=3, subtype="COLOR", min=0.0, max=1.0,
                                default=(1.0, 1.0, 1.0))
    opacity: FloatProperty(update=_driven_changed, name="Opacity", min=0.0, max=1.0, default=0.3,
                           description="Opacity per unit distance inside the region")
    voxels: IntProperty(name="Voxels", default=0, description="Voxels inside when proposed")

    def to_tf(self) -> LHRegionTF:
        return LHRegionTF(self.fl_lo, self.fl_hi, self.fh_lo, self.fh_hi, tuple(self.colour), self.opacity)


def _segment_changed(self, context):
    sync_segment(self)


class PETCT_SegmentProps(bpy.types.PropertyGroup):
    """One segment of the study: its mask grid in the study's VDB, its surface
    mesh and its measurements. `name` is the segment's name from its file."""
    grid: StringProperty(name="Grid", description="The mask grid in the study's VDB (seg_1, seg_2, ...)")
    source: StringProperty(name="Source", description="RTSTRUCT, SEG or label map")
    label: IntProperty(name="Label", description="Label value, segment number or ROI number in its file")
    show: BoolProperty(name="Show", default=True, update=_segment_changed, description="Show the segment's surface")
    colour: FloatVectorProperty(name="Colour", size=3, subtype="COLOR", min=0.0, max=1.0, default=(0.1, 0.9, 0.2),
                                update=_segment_changed)
    opacity: FloatProperty(name="Opacity", min=0.0, max=1.0, default=1.0, update=_segment_changed,
                           description="Opacity of the segment's surface")
    volume_ml: FloatProperty(name="Volume (ml)", default=0.0, description="Mask volume at its own lattice")
    mesh: PointerProperty(name="Surface", type=bpy.types.Object, description="The segment's surface mesh object")
    measurements: StringProperty(name="Measurements", default="",
                                 description="The last VOI measurements (JSON record, core/voi.py)")


class PETCT_GridMapProps(bpy.types.PropertyGroup):
    """One image grid's object-space (mm) -> voxel index map, set at import (study.index_map):
    index = rows @ p + offset, for the material's In Grid masks and the cutaway's box."""
    key: StringProperty(name="Modality", description="The grid's modality key (ct, pet, mr)")
    rows: FloatVectorProperty(name="Rows", size=9, description="The 3x3 matrix, row by row")
    offset: FloatVectorProperty(name="Offset", size=3)
    size: IntVectorProperty(name="Voxels", size=3, min=1)

    def to_map(self) -> dict:
        r = list(self.rows)
        return {"rows": [r[0:3], r[3:6], r[6:9]], "offset": list(self.offset), "size": [float(n) for n in self.size]}


class PETCT_StudyProps(bpy.types.PropertyGroup):
    is_study: BoolProperty(name="Is Study", default=False)
    ct: PointerProperty(type=PETCT_ModalityProps)
    pet: PointerProperty(type=PETCT_ModalityProps)
    mr: PointerProperty(type=PETCT_ModalityProps)
    fusion_ratio: FloatProperty(update=_driven_changed, name="Fusion Ratio", min=0.0, max=1.0, default=0.5,
                                description="PET weight: 0 shows CT alone, 1 PET alone")
    mr_weight: FloatProperty(update=_driven_changed, name="MR Weight", min=0.0, max=1.0, default=0.0,
                             description="MR share of the fusion: CT and PET share the rest by the fusion ratio")
    unit_distance_mm: FloatProperty(update=_driven_changed, name="Unit Distance (mm)", min=1e-4, default=1.0,
                                    description="Thickness whose opacity the spike gives")
    projection: EnumProperty(update=_driven_changed, name="Projection", default="composite",
                             items=[(key, label, text) for key, (label, text) in PROJECTIONS.items()],
                             description="How a ray becomes a pixel: the transfer functions' emission and "
                                         "absorption, or each modality's maximum, minimum or mean along it "
                                         "(drawn by the viewport's preview and Render Reference; Cycles and "
                                         "EEVEE composite only)")
    min_spacing_mm: FloatProperty(name="Smallest Voxel (mm)", default=1.0, min=1e-6,
                                  description="Smallest voxel spacing of the study's grids (set at import)")
    warning: StringProperty(name="Warning", default="",
                            description="What the import was told to accept (images fused although "
                                        "their frames of reference or patients differ); shown for as "
                                        "long as the study exists")

    # The real-time preview (addon/render/preview.py) and its clipping.
    preview_enabled: BoolProperty(name="Preview", default=True, update=_preview_toggled,
                                  description="Draw the fused study in the viewport with the slicing preview "
                                              "(instead of Blender's own volume display)")
    preview_quality: EnumProperty(
        name="Quality", default="ADAPTIVE",
        items=[("ADAPTIVE", "Adaptive", "Interactive while the view or a setting changes, full when still"),
               ("INTERACTIVE", "Interactive", "Always one plane per voxel at half resolution"),
               ("FULL", "Full", "Always two planes per voxel at full resolution")])
    preview_bits: EnumProperty(name="Texture Bits", default="16",
                               items=[("16", "16-bit float", "Half-float 3D textures"),
                                      ("8", "8-bit", "8-bit 3D textures over each grid's value range")])
    preview_preintegrated: BoolProperty(
        name="Pre-integrated", default=False,
        description="Average each spike over the value range between planes (for spikes narrower "
                    "than the value change from one plane to the next)")
    clip_min: FloatVectorProperty(update=_clip_changed, name="Clip Min", size=3, min=0.0, max=1.0,
                                  default=(0.0, 0.0, 0.0), subtype="XYZ",
                                  description="Box clip: lower bound, fraction of each axis")
    clip_max: FloatVectorProperty(update=_clip_changed, name="Clip Max", size=3, min=0.0, max=1.0,
                                  default=(1.0, 1.0, 1.0), subtype="XYZ",
                                  description="Box clip: upper bound, fraction of each axis")
    clip_handles: BoolProperty(name="Handles", default=True,
                               description="Drag the clip box's faces in the viewport (arrows on the active study)")
    use_clip_plane: BoolProperty(update=_clip_changed, name="Clip Plane", default=False,
                                 description="Cut the study with a free plane (keeps the side behind its normal)")
    clip_plane_normal: FloatVectorProperty(name="Normal", size=3, default=(0.0, 0.0, 1.0), subtype="DIRECTION")
    clip_plane_offset: FloatProperty(name="Offset", min=-1.0, max=1.0, default=0.0,
                                     description="Plane position from the study's centre, -1 to 1 across it")

    # The LH classification: regions over the classified modality's FL and FH.
    lh_enabled: BoolProperty(update=_driven_changed, name="Use LH Regions", default=False,
                             description="Colour the classified modality by its (FL, FH) regions "
                                         "instead of its spike and lookup table")
    lh_modality: EnumProperty(name="Classified", default="ct", items=enum_items())
    lh_regions: CollectionProperty(type=PETCT_LHRegionProps)
    lh_active_region: IntProperty(name="Active Region", default=0)
    lh_record: StringProperty(name="Classification", default="",
                              description="The last classification (JSON: modality, method, thresholds, "
                                          "proposed regions); empty while unclassified")
    lh_image: PointerProperty(name="LH Histogram", type=bpy.types.Image,
                              description="The LH histogram image of the last classification")

    # The study's image grids, each with its object -> index map: the manifest every layer reads.
    grid_maps: CollectionProperty(type=PETCT_GridMapProps, name="Grids")
    # Files saved before the manifest was typed kept it as JSON here; read once (study.migrate_properties).
    index_maps_json: StringProperty(name="Index Maps (old files)", default="", options={"HIDDEN"})

    def index_maps(self) -> dict:
        """Modality key -> {"rows", "offset", "size"} of each image grid the study holds."""
        return {m.key: m.to_map() for m in self.grid_maps}

    def set_index_maps(self, maps: dict):
        self.grid_maps.clear()
        for key, m in maps.items():
            item = self.grid_maps.add()
            item.key = key
            item.rows = [float(v) for row in m["rows"] for v in row]
            item.offset = [float(v) for v in m["offset"]]
            item.size = [int(round(float(n))) for n in m["size"]]

    def classified(self) -> bool:
        """Whether the study holds FL/FH grids from a classification (lh_record is set)."""
        return bool(self.lh_record)

    # Segments and their measurements.
    segments: CollectionProperty(type=PETCT_SegmentProps)
    active_segment: IntProperty(name="Active Segment", default=0)
    mtv_suv: FloatProperty(name="MTV SUV", min=0.0, default=2.5,
                           description="Metabolic tumour volume: voxels at or above this SUV")
    mtv_percent: FloatProperty(name="MTV %max", min=0.0, max=100.0, default=41.0,
                               description="Metabolic tumour volume: voxels at or above this percentage of SUVmax")

    def lh_active(self) -> bool:
        """The classified modality is drawn by its LH regions (switched on, and there are some)."""
        return self.lh_enabled and len(self.lh_regions) > 0

    def lh_tfs(self) -> tuple:
        return tuple(r.to_tf() for r in self.lh_regions[:MAX_LH_REGIONS])

    def has(self, key: str) -> bool:
        """Whether the study holds that image modality's grid (its key: ct, pet, mr)."""
        return key in self.index_maps()

    def has_mr(self) -> bool:
        return self.has("mr")

    def styled_keys(self) -> tuple:
        """The images the study has, each styled by its property group (an MR's share
        counts only where there is one: transfer.fusion_shares)."""
        return tuple(m.key for m in IMAGES if self.has(m.key))

    def to_params(self) -> FusionParams:
        styles = {key: getattr(self, key).to_style() for key in self.styled_keys()}
        params = FusionParams(styles, self.fusion_ratio, self.unit_distance_mm, self.mr_weight, self.projection)
        classified = params.styles.get(self.lh_modality)
        if self.lh_active() and classified is not None:
            classified.regions = self.lh_tfs()
        return params

    def set_params(self, p: FusionParams):
        for key, style in p.styles.items():   # a modality the parameters lack keeps its style
            getattr(self, key).set_style(style)
        if "mr" in p.styles:
            self.mr_weight = p.mr_weight
        self.fusion_ratio, self.unit_distance_mm, self.projection = p.ratio, p.unit_distance_mm, p.projection


CLASSES = (PETCT_ModalityProps, PETCT_LHRegionProps, PETCT_SegmentProps, PETCT_GridMapProps, PETCT_StudyProps)


def _render_from_data_toggled(self, context):
    if self.petct_render_from_data:
        from ..scene.render_settings import sync
        sync(self)


def register_props():
    bpy.types.Object.petct = PointerProperty(type=PETCT_StudyProps)
    bpy.types.Scene.petct_render_from_data = BoolProperty(
        name="Render Settings from the Study", default=True, update=_render_from_data_toggled,
        description="Keep EEVEE's volume samples, tile and range and Cycles' volume step set from the "
                    "studies' data, camera and cuts, so that F12 renders what the extension renders")
    # The viewport probe's last reading (JSON, operators/segments.py): for scripts to read.
    bpy.types.WindowManager.petct_probe = StringProperty(name="Probe", default="")


def unregister_props():
    del bpy.types.Scene.petct_render_from_data
    del bpy.types.WindowManager.petct_probe
    del bpy.types.Object.petct
