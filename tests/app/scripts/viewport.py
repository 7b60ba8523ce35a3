"""The fused preview in the live viewport: what it shows against an offscreen render of the
same view and projection matrices, in Solid and Material Preview, perspective,
orthographic and camera views; meshes in front of and behind the study; controls
changing the image. Each case: a screenshot of the background (study hidden), one with
the study, and the offscreen RGBA; the test composites the offscreen over the background."""
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bpy  # noqa: E402
from mathutils import Vector  # noqa: E402

import driver as d  # noqa: E402

mod = d.preview_module()
S = {}
REDRAWS = 20     # Material Preview accumulates its samples over redraws


def case(name):
    d.preview_case(name, REDRAWS)


def setup():
    d.plain_viewport("SOLID")
    d.study().hide_set(True)
    return 0.3


def calibrate():
    d.calibrate_display()
    obj = d.study()
    obj.hide_set(False)
    obj.petct.preview_quality = "FULL"
    d.frame_study(obj)
    d.RESULT["display_type"] = obj.display_type
    d.RESULT["modifiers"] = [(m.name, m.show_viewport, m.show_render) for m in obj.modifiers]
    return 1.0


def solid_perspective():
    case("solid_persp")


def first_frame():
    """The first frame drawn into a new viewport target (the region resized, the quality
    changed; while interactive the fitted resolution changes from frame to frame) shows
    the study like every later one. Blender 5.2 leaves another framebuffer bound after
    an offscreen is created in a draw callback: that frame's composite went nowhere."""
    composite = mod.viewport.composite   # where the draw handler looks it up
    mod.viewport.composite = lambda *args, **kw: None
    try:
        d.screenshot("first_frame_background", redraws=REDRAWS)
    finally:
        mod.viewport.composite = composite
    d.drop_viewport_targets()
    d.screenshot("first_frame", redraws=1)
    d.preview_offscreen("first_frame")
    d.RESULT.setdefault("last_frames", {})["first_frame"] = mod.last_frame()


def material_preview():
    _win, _area, _region, space = d.view3d()
    space.shading.type = "MATERIAL"
    space.shading.use_scene_world = True
    S["material_since"] = time.monotonic()
    return 2.0


def material_compiled():
    """EEVEE compiles its shaders in the background and draws a grey placeholder meanwhile:
    wait for it (a redraw no longer takes the time a compile needs, now that still frames are
    only composited)."""
    d.redraw(1)
    if bpy.app.is_job_running("SHADER_COMPILATION") and time.monotonic() - S["material_since"] < 120:
        return d.Again(0.5)
    d.RESULT["material_compile_s"] = round(time.monotonic() - S["material_since"], 1)
    return 1.0


def material_shot():
    case("material_persp")
    _win, _area, _region, space = d.view3d()
    space.shading.type = "SOLID"


def ortho():
    _win, _area, _region, space = d.view3d()
    with d.override():
        bpy.ops.view3d.view_axis(type="FRONT")
    space.region_3d.view_perspective = "ORTHO"
    d.frame_study()
    return 0.5


def ortho_shot():
    case("solid_ortho")


def camera_view():
    _win, _area, _region, space = d.view3d()
    space.region_3d.view_perspective = "CAMERA"
    return 0.5


def camera_shot():
    case("camera")
    _win, _area, _region, space = d.view3d()
    space.region_3d.view_perspective = "PERSP"
    with d.override():
        bpy.ops.view3d.view_axis(type="FRONT")
        bpy.ops.view3d.view_orbit(angle=0.5, type="ORBITUP")
    space.region_3d.view_perspective = "PERSP"
    d.frame_study()


def _study_centre():
    obj = d.study()
    return sum((obj.matrix_world @ Vector(c) for c in obj.bound_box), Vector()) / 8


def mesh_in_front():
    """A small cube between the eye and the study's centre."""
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    _win, _area, region, space = d.view3d()
    rv3d = space.region_3d
    centre = _study_centre()
    eye = rv3d.view_matrix.inverted().translation
    at = centre + (eye - centre).normalized() * 0.2
    bpy.ops.mesh.primitive_cube_add(size=0.03, location=at)
    win = d.view3d()[0]
    d.RESULT["cube_screen"] = list(d.to_screen(region, win, *location_3d_to_region_2d(region, rv3d, at)))
    return 0.3


def mesh_in_front_shot():
    d.screenshot("cube_front", redraws=2)
    obj = bpy.context.active_object
    obj.hide_set(True)
    d.screenshot("cube_hidden", redraws=2)
    bpy.data.objects.remove(obj)


def opaque_with_plane_behind():
    """Opaque CT tissue: a large plane behind the study must not show through it."""
    ct = d.study().petct.ct
    ct.alpha_min = ct.alpha_max = 1.0
    d.screenshot("opaque", redraws=2)
    _win, _area, _region, space = d.view3d()
    eye = space.region_3d.view_matrix.inverted().translation
    centre = _study_centre()
    direction = (centre - eye).normalized()
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=centre + direction * 0.4)
    plane = bpy.context.active_object
    plane.rotation_mode = "QUATERNION"
    plane.rotation_quaternion = direction.to_track_quat("Z", "Y")
    return 0.3


def plane_shot():
    d.screenshot("opaque_plane_behind", redraws=2)
    bpy.data.objects.remove(bpy.context.active_object)
    ct = d.study().petct.ct
    ct.alpha_min, ct.alpha_max = 0.0, 0.12


def controls_change_image():
    """The fusion ratio, the spike centre, the LUT and the clip plane, one at a time."""
    p = d.study().petct
    d.screenshot("control_default", redraws=2)
    p.fusion_ratio = 0.0                      # CT alone: the PET hot spots go
    d.screenshot("control_ct_only", redraws=2)
    p.fusion_ratio = 0.7
    centre = p.pet.centre
    p.pet.centre = 40.0                       # a spike above every uptake: PET goes
    d.screenshot("control_pet_spike", redraws=2)
    p.pet.centre = centre
    p.pet.lut = "grayscale"                   # hot spots grey instead of orange
    d.screenshot("control_lut", redraws=2)
    p.pet.lut = "hot"
    p.clip_max = (0.5, 1.0, 1.0)              # the patient's left half removed
    d.screenshot("control_clip", redraws=2)
    p.clip_max = (1.0, 1.0, 1.0)


def reduced_textures():
    """A study beyond the GPU's limits (the 3D texture limit made small here): the viewport
    shows it block-averaged, like its offscreen render, and the panel's line says so."""
    grid_module = d.extension_module("addon.core.grid")
    d.RESULT["texture_summary"] = mod.texture_summary(d.study())
    obj = d.study()
    d.RESULT["full_ct_size"] = list(mod.study_textures(obj, obj.petct.preview_bits).modalities["ct"].size)
    d.RESULT["limit"] = limit = max(d.RESULT["full_ct_size"]) // 2 + 1
    saved = grid_module.MAX_3D_TEXELS
    grid_module.MAX_3D_TEXELS = limit
    mod._study_cache.clear()
    try:
        case("reduced")
        d.RESULT["reduced_summary"] = mod.texture_summary(obj)
        d.RESULT["reduced_ct_size"] = list(mod.study_textures(obj, obj.petct.preview_bits).modalities["ct"].size)
    finally:
        grid_module.MAX_3D_TEXELS = saved
        mod._study_cache.clear()


def classify():
    """The study LH-classified in place (the operator's execute path), its proposed regions
    switched on: the viewport then draws the CT by its (FL, FH) regions."""
    bpy.context.view_layer.objects.active = d.study()
    with d.override():
        d.RESULT["classify"] = sorted(bpy.ops.petct.classify_lh())
    p = d.study().petct
    d.RESULT["lh"] = {"enabled": p.lh_enabled, "regions": len(p.lh_regions),
                      "visible": sum(1 for r in p.lh_regions if r.opacity > 0)}
    return 1.0


def classified_shot():
    case("lh_classified")


# ---------------------------------------------------------------- Adaptive: a still view refined


def _orbit(angle=0.03):
    from mathutils import Euler
    _win, _area, _region, space = d.view3d()
    space.region_3d.view_rotation.rotate(Euler((0.0, 0.0, angle)))


def adaptive_start():
    """Adaptive quality, the view orbited a little: interactive frames, then refinement."""
    d.study().petct.preview_quality = "ADAPTIVE"
    _orbit()
    S.update(changed=time.monotonic(), kinds=[], moved=False)
    d.redraw(1)
    return 0.0


def adaptive_refining():
    """Polled from the event loop (the refinement's steps are redraws it asks for): once a
    step has run, the view moves again: the next redraw is interactive, the step abandoned."""
    last = d.preview_module().last_redraw()
    S["kinds"].append(last.get("kind"))
    if last.get("kind") != "refine" and time.monotonic() - S["changed"] < 20:
        return d.Again(0.02)
    _orbit()
    S["changed"] = time.monotonic()
    d.redraw(1)
    after = d.preview_module().last_redraw()
    d.RESULT["adaptive_moved"] = {"before": last, "after": after}
    return 0.0


def adaptive_full():
    last = mod.last_frame()
    if not (last.get("done_at", 0) > S["changed"] and last["quality"].startswith("full")) \
            and time.monotonic() - S["changed"] < 30:
        S["kinds"].append(mod.last_redraw().get("kind"))
        return d.Again(0.02)
    _win, _area, region, _space = d.view3d()
    d.redraw(1)
    d.RESULT["adaptive"] = {"last_frame": last, "region": [region.width, region.height],
                            "after_refined": mod.last_redraw(), "kinds": S["kinds"]}
    case("adaptive")
    d.study().petct.preview_quality = "FULL"
    return 0.3


d.run([setup, calibrate, solid_perspective, first_frame, material_preview, material_compiled, material_shot, ortho, ortho_shot,
       camera_view, camera_shot, mesh_in_front, mesh_in_front_shot, opaque_with_plane_behind,
       plane_shot, controls_change_image, reduced_textures, adaptive_start, adaptive_refining, adaptive_full,
       classify, classified_shot])
