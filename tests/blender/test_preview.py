"""The GPU slicing preview against the reference ray marcher (SPEC 7), and its plumbing."""
import os

import numpy as np
import pytest

from conftest import import_phantom, run_python
from helpers import thin_spike_case
from petct_fusion.addon.core.imageio import compare

SIZE = (128, 128)


@pytest.fixture(scope="module")
def phantom_blend(blender, tmp_path_factory):
    return import_phantom(tmp_path_factory, "preview", 3, 6)[0]


@pytest.fixture
def phantom(phantom_blend):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    scene = commands.open_blend(phantom_blend)
    return scene, study.find_study(scene)


def test_full_quality_matches_the_reference(phantom):
    """SPEC 7 on the phantom (perspective scene camera): measured RMSE 0.0016 at full
    quality (a plane per voxel), 0.0041 at interactive (a plane every two voxels)."""
    from petct_fusion.addon import commands
    scene, _ = phantom
    ref, _ = commands.render_image(scene, "reference", SIZE)
    full, _ = commands.render_image(scene, "preview", SIZE, quality="full")
    interactive, _ = commands.render_image(scene, "preview", SIZE, quality="interactive")
    assert ref.max() > 0.2
    assert compare(full, ref)["rmse"] <= 0.003
    assert compare(interactive, ref)["rmse"] <= 0.006


def test_eight_bit_textures_stay_close(phantom):
    from petct_fusion.addon import commands
    scene, obj = phantom
    ref, _ = commands.render_image(scene, "reference", SIZE)
    obj.petct.preview_bits = "8"
    eight, _ = commands.render_image(scene, "preview", SIZE)
    assert compare(eight, ref)["rmse"] <= 0.003  # measured 0.0016, as 16-bit


def test_error_falls_as_planes_get_closer(phantom):
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import reference, slicing
    scene, obj = phantom
    pytest.importorskip("bpy").context.view_layer.update()
    cam = study.camera_model(scene, size=(64, 64))
    textures = preview.study_textures(obj)
    ref = reference.render(textures.grids, obj.petct.to_params(), cam)
    errors = []
    for planes_per_voxel in (0.25, 1.0, 4.0):
        q = slicing.Quality("test", planes_per_voxel, 4096, 1.0)
        image, plan = preview.render_array(textures, obj.petct.to_params(), cam, q)
        errors.append(compare(image, ref)["rmse"])
    assert errors[0] > errors[1] > errors[2]


def test_parameter_changes_upload_no_volume(phantom):
    """A TF, LUT window or fusion change only changes uniforms (the paper's interaction)."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import preview
    scene, obj = phantom
    first, _ = commands.render_image(scene, "preview", (48, 48))
    uploads = preview.StudyTextures.uploads
    obj.petct.fusion_ratio = 0.9
    obj.petct.ct.centre += 200
    obj.petct.pet.window_hi *= 0.5
    second, _ = commands.render_image(scene, "preview", (48, 48))
    assert preview.StudyTextures.uploads == uploads
    assert compare(first, second)["rmse"] > 0.01
    ref, _ = commands.render_image(scene, "reference", (48, 48))
    assert compare(second, ref)["rmse"] <= 0.006


def test_clipping_cuts_the_study(phantom):
    from petct_fusion.addon import commands
    scene, obj = phantom
    whole, _ = commands.render_image(scene, "preview", (48, 48))
    obj.petct.clip_max = (0.5, 1.0, 1.0)
    half, _ = commands.render_image(scene, "preview", (48, 48))
    obj.petct.clip_max = (1.0, 1.0, 1.0)
    obj.petct.use_clip_plane = True
    obj.petct.clip_plane_normal = (1.0, 0.0, 0.0)
    obj.petct.clip_plane_offset = 0.0
    plane, _ = commands.render_image(scene, "preview", (48, 48))
    assert half.sum() < 0.8 * whole.sum() and plane.sum() < 0.8 * whole.sum()
    assert compare(half, plane)["rmse"] < 0.02  # the same cut, by a box and by a plane


@pytest.mark.parametrize("view", ["axial", "coronal", "sagittal"])
def test_orthogonal_views_render_a_slab(phantom, view):
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.core import slicing
    scene, obj = phantom
    bpy = pytest.importorskip("bpy")
    with bpy.context.temp_override(active_object=obj, object=obj):
        assert bpy.ops.petct.orthogonal_view(view=view, centre=0.5, thickness=0.1) == {"FINISHED"}
    textures = preview.study_textures(obj)
    lo, hi = slicing.study_box(list(textures.grids.values()))
    cam = slicing.orthogonal_camera(lo, hi, view, 48, 48)
    from petct_fusion.addon.scene import study
    image, plan = preview.render_array(textures, obj.petct.to_params(), cam, "full",
                                       clip=study.clip_of(obj))
    assert np.isfinite(image).all() and image.max() > 0.01
    assert plan.box_hi[slicing.ORTHO_VIEWS[view][0]] - plan.box_lo[slicing.ORTHO_VIEWS[view][0]] < \
        0.11 * (hi - lo)[slicing.ORTHO_VIEWS[view][0]]


def test_projection_matches_blenders_camera(phantom):
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import slicing
    bpy = pytest.importorskip("bpy")
    scene, _ = phantom
    cam = scene.camera
    for kind in ("PERSP", "ORTHO"):
        cam.data.type = kind
        cam.data.shift_x, cam.data.shift_y = 0.05, -0.02
        blender_proj = np.array(cam.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=160, y=90))
        ours = slicing.projection_matrix(study.camera_model(scene, size=(160, 90)))
        assert np.allclose(ours, blender_proj, atol=1e-5), kind


def test_real_study_full_quality(blender, tmp_path_factory):
    """SPEC 7 on IBSI STS-001 (perspective scene camera, default look)."""
    from conftest import shared_data_path
    from petct_fusion.addon import commands
    root = shared_data_path("ibsi_sts001_petct_mr", "dicom")
    blend = str(tmp_path_factory.mktemp("ibsi_preview") / "ibsi.blend")
    commands.import_study(os.path.join(root, "CT", "image"), os.path.join(root, "PET", "image"), blend,
                          log=lambda m: None)
    scene = commands.open_blend(blend)
    ref, _ = commands.render_image(scene, "reference", SIZE)
    full, _ = commands.render_image(scene, "preview", SIZE)
    assert ref.max() > 0.1
    assert compare(full, ref)["rmse"] <= 0.02


def test_draw_handler_follows_registration(blender):
    import petct_fusion
    from petct_fusion.addon.render import preview
    assert preview.is_registered()
    petct_fusion.unregister()
    try:
        assert not preview.is_registered() and not preview._study_cache
    finally:
        petct_fusion.register()
    assert preview.is_registered()


def test_cli_renders_the_preview(phantom_blend, tmp_path):
    out = tmp_path / "preview.png"
    proc = run_python(["-m", "petct_fusion", "render", phantom_blend, "--engine", "preview",
                       "--quality", "interactive", "--size", "64", "48", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and '"quality": "interactive"' in proc.stdout


def test_preintegration_shows_a_spike_thinner_than_the_value_step(blender):
    """A 6 HU spike on a shell whose value changes 100 HU per voxel along the view: planes a
    voxel apart step over it. Against a converged reference (1/64 voxel step), measured
    RMSE: plain 0.040, pre-integrated 0.007 (full quality); the reference's own SPEC step
    (a quarter voxel) is off by 0.022."""
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.core import reference
    ct, params, cam = thin_spike_case()
    textures = preview.StudyTextures({"ct": ct})
    ref = reference.render({"ct": ct}, params, cam, step_m=2e-3 / 64)
    plain, _ = preview.render_array(textures, params, cam, "full")
    builds = textures.table_builds
    pre, _ = preview.render_array(textures, params, cam, "full", preintegrate=True)
    assert textures.table_builds == builds + 1
    assert compare(plain, ref)["rmse"] > 0.03
    assert compare(pre, ref)["rmse"] < 0.012
    params.ratio = 0.5  # a fusion change reuses the table; a TF change rebuilds it
    preview.render_array(textures, params, cam, "full", preintegrate=True)
    assert textures.table_builds == builds + 1
    params.styles["ct"].spike.centre += 50
    preview.render_array(textures, params, cam, "full", preintegrate=True)
    assert textures.table_builds == builds + 2


def test_a_grid_beyond_the_gpu_limits_is_reduced_said_and_still_close(phantom, monkeypatch):
    """A CT larger than the 3D texture limit (here made small) is shown block-averaged,
    never a failed allocation: the panel's line says so, the planes follow the reduced
    lattice, and the image stays near the full-resolution reference (measured RMSE 0.0056
    with the CT's 104x80x66 texture reduced 2x2x2, an eighth of its memory, against 0.0016
    unreduced)."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.core import grid as grid_module
    scene, obj = phantom
    ref, _ = commands.render_image(scene, "reference", SIZE)
    preview._study_cache.clear()
    full = preview.study_textures(obj)
    assert "reduced" not in full.summary() and "GPU textures" in full.summary()
    ct_shape = full.modalities["ct"].size
    monkeypatch.setattr(grid_module, "MAX_3D_TEXELS", max(ct_shape) // 2 + 1)
    preview._study_cache.clear()
    textures = preview.study_textures(obj)
    ct = textures.modalities["ct"]
    assert ct.full_shape == ct_shape and max(ct.size) <= max(ct_shape) // 2 + 1 and max(ct.reduction) == 2
    assert textures.texture_bytes < full.texture_bytes
    assert "CT reduced" in preview.texture_summary(obj)
    image, _ = commands.render_image(scene, "preview", SIZE, quality="full")
    assert compare(image, ref)["rmse"] <= 0.01
    preview._study_cache.clear()


@pytest.fixture(scope="module")
def ibsi_textures(blender, tmp_path_factory):
    """The IBSI STS-001 CT (0.98 x 0.98 x 3.27 mm) and PET, as the preview holds them."""
    from conftest import shared_data_path
    from petct_fusion.addon import commands
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.scene import study
    root = shared_data_path("ibsi_sts001_petct_mr", "dicom")
    blend = str(tmp_path_factory.mktemp("ibsi_preview") / "ibsi.blend")
    commands.import_study(os.path.join(root, "CT", "image"), os.path.join(root, "PET", "image"), blend,
                          log=lambda m: None)
    scene = commands.open_blend(blend)
    obj = study.find_study(scene)
    obj.petct.fusion_ratio = 0.42
    return obj, preview.study_textures(obj)


def _tilted_camera(grids, axis: int, tilt_deg: float, size=(96, 72)):
    """A perspective camera looking along grid axis `axis`, tilted by tilt_deg off it."""
    from petct_fusion.addon.core.camera import CameraModel
    from petct_fusion.addon.core.slicing import study_box
    lo, hi = study_box(list(grids))
    centre, radius = (lo + hi) / 2, np.linalg.norm(hi - lo) / 2
    along = np.eye(3)[axis]
    across = np.cross(along, [1.0, 0, 0] if axis == 2 else [0, 0, 1.0])
    across /= np.linalg.norm(across)
    t = np.deg2rad(tilt_deg)
    forward = np.cos(t) * along + np.sin(t) * across
    up = across - forward * (across @ forward)
    up /= np.linalg.norm(up)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = np.cross(forward, up), up, -forward, centre - forward * 2.6 * radius
    return CameraModel(m, *size, "PERSP", 50.0, 36.0, 24.0, "AUTO", 1.0, 0, 0, 0.01, 5.0)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_views_close_to_a_grid_axis_show_no_bands(ibsi_textures, axis):
    """Planes nearly parallel to the slices of an anisotropic CT: with one plane per voxel
    footprint along the view (one per 3.27 mm slice along z) they aliased with the slices
    into hard bands (RMSE 0.0052-0.0056 along z at 0-5 degrees, the other axes 0.0012-0.0017);
    spaced by the smallest voxel, every axis measures 0.0008-0.0017."""
    from petct_fusion.addon.render import preview
    from petct_fusion.addon.core import reference
    obj, textures = ibsi_textures
    params = obj.petct.to_params()
    grids = textures.grids
    for tilt in (2.0, 5.0):
        cam = _tilted_camera(grids.values(), axis, tilt)
        ref = reference.render(grids, params, cam)
        image, _plan = preview.render_array(textures, params, cam, "full", **preview._draw_options(obj))
        assert ref.max() > 0.1
        assert compare(image, ref)["rmse"] <= 0.003, (axis, tilt)


def test_a_frame_drawn_a_few_planes_at_a_time_equals_the_whole_frame(ibsi_textures):
    """The viewport refines a still view a step per redraw: the frame drawn in parts of 7
    planes (bound again between parts, as across redraws) is the frame drawn at once."""
    import gpu
    from petct_fusion.addon.render import preview
    obj, textures = ibsi_textures
    params = obj.petct.to_params()
    cam = _tilted_camera(textures.grids.values(), 1, 20.0, size=(64, 48))
    whole, plan = preview.render_array(textures, params, cam, "full", **preview._draw_options(obj))
    offscreen = gpu.types.GPUOffScreen(64, 48, format="RGBA32F")
    try:
        with offscreen.bind():
            gpu.state.active_framebuffer_get().clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            frame = preview.SliceFrame(textures, params, preview.View.from_camera(cam),
                                       preview.frame_quality(textures, params, "full"), **preview._draw_options(obj))
        for first in range(0, frame.plan.planes, 7):
            with offscreen.bind():
                frame.draw(first, first + 7)
        parts = preview.buffer_array(offscreen.texture_color.read()).reshape(48, 64, 4)[::-1, :, :3]
    finally:
        offscreen.free()
    assert frame.plan.planes == plan.planes > 14 and whole.max() > 0.1
    assert np.abs(parts - whole).max() <= 1e-6


def test_the_glsl_ships_as_files_and_a_compile_error_names_the_file(blender):
    """The preview's and LH's GLSL are files in addon/render/shaders/, read once; the slice fragment
    gets one block per modality and keeps the file's line numbers after it (#line); a
    shader that does not compile raises an error naming its file."""
    import gpu
    from petct_fusion.addon.render import preview, shaders
    from petct_fusion.addon.render.preview import programs
    names = sorted(f for f in os.listdir(shaders.FOLDER) if f.endswith(".glsl"))
    assert {"slice.vert.glsl", "slice.frag.glsl", "slice_modality.glsl", "lh_track.comp.glsl"} <= set(names)
    preview.ensure_gpu()
    fragment = programs._slice_fragment()
    file_lines = shaders.source("slice.frag.glsl").split("\n")
    at = next(n for n, line in enumerate(file_lines) if line.strip() == "FUSE_MODALITIES")
    assert f"#line {at + 2}" in fragment and "FUSE_MODALITIES" not in fragment
    assert programs.slice_shader() is programs.slice_shader()        # built once
    shaders._sources["broken.frag.glsl"] = "void main()\n{\n  fragColor = vec4(undefined_name);\n}\n"
    try:
        info = gpu.types.GPUShaderCreateInfo()
        info.vertex_in(0, "VEC2", "pos")
        info.fragment_out(0, "VEC4", "fragColor")
        with pytest.raises(RuntimeError, match="addon/render/shaders/broken.frag.glsl did not compile"):
            shaders.create(info, {"vertex": "composite.vert.glsl", "fragment": "broken.frag.glsl"})
    finally:
        del shaders._sources["broken.frag.glsl"]


@pytest.mark.parametrize("projection", ["mip", "minip", "mean"])
def test_the_preview_draws_each_projection_as_the_reference_does(phantom, projection):
    """The preview's projection pass (one ray-marching fragment per pixel at the reference's
    sample positions) against the reference, the phantom's PET alone and fused with its CT,
    from the scene camera (perspective). Measured at 64x64: RMSE 3e-5 (MIP), 0 to 2.6e-4 (MinIP),
    7e-5 to 8e-5 (mean); interactive quality (half the samples) 4e-4 to 2.1e-3."""
    from petct_fusion.addon import commands
    scene, obj = phantom
    for ratio in (1.0, 0.7):
        obj.petct.fusion_ratio = ratio
        ref, _ = commands.render_image(scene, "reference", (64, 64), projection=projection)
        gpu, _ = commands.render_image(scene, "preview", (64, 64), quality="full", projection=projection)
        assert ref.max() > (0.01 if projection == "minip" else 0.1) and np.isfinite(gpu).all()
        assert compare(gpu, ref)["rmse"] <= 0.001, (projection, ratio, compare(gpu, ref))


def test_the_studys_projection_reaches_every_path_and_blenders_engines_refuse_it(phantom, capsys):
    """The study's Projection setting is what the preview (viewport and offscreen) and the
    reference draw when no command overrides it; a Cycles or EEVEE render of it is refused in
    one line (the CLI's path), and F12 posts an error report naming what to do."""
    from petct_fusion.addon import commands
    from petct_fusion.addon.core.errors import InputError
    from petct_fusion.addon.host import reports
    from petct_fusion.addon.scene import render_settings
    scene, obj = phantom
    obj.petct.fusion_ratio = 1.0
    composite, _ = commands.render_image(scene, "preview", (32, 32))
    obj.petct.projection = "mip"
    assert obj.petct.to_params().projection == "mip"
    study_mip, _ = commands.render_image(scene, "preview", (32, 32))
    told_mip, _ = commands.render_image(scene, "preview", (32, 32), projection="mip")
    assert np.array_equal(study_mip, told_mip) and not np.allclose(study_mip, composite, atol=0.01)
    reference_mip, _ = commands.render_image(scene, "reference", (32, 32))
    assert compare(study_mip, reference_mip)["rmse"] <= 0.001
    with pytest.raises(InputError, match="drawn by --engine preview or reference only: EEVEE composites"):
        commands.render_image(scene, "eevee", (32, 32))
    scene.render.engine = "CYCLES"
    capsys.readouterr()
    render_settings._on_render_init(scene)      # in the application: an ERROR report (popup, Info log)
    told = reports.pending() or capsys.readouterr().err     # without a window: standard error
    assert "not as its mip projection" in str(told) and "set Projection to Composite" in str(told)
    obj.petct.projection = "composite"
