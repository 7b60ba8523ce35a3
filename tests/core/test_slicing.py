"""The preview's slicing geometry (bpy-free): planes, polygons, spacing, clipping, views."""
import numpy as np
import pytest

from petct_fusion.addon.core import slicing
from petct_fusion.addon.core.camera import CameraModel
from petct_fusion.addon.core.grid import Grid, scaled_affine


def _grid(shape=(10, 10, 10), spacing=(2.0, 2.0, 2.0), origin=(0.0, 0.0, 0.0), modality="ct"):
    return Grid(np.zeros(shape, np.float32), scaled_affine(spacing, origin), modality, "HU")


def _area(poly):
    c = poly.mean(axis=0)
    return 0.5 * sum(np.linalg.norm(np.cross(poly[i] - c, poly[(i + 1) % len(poly)] - c))
                     for i in range(len(poly)))


def test_axis_aligned_plane_cuts_the_box_in_a_square():
    (poly,) = slicing.plane_polygons([0, 0, 0], [1, 1, 1], [0.5, 0.5, 5], [0, 0, -1], [4.5])
    assert len(poly) == 4
    assert np.allclose(poly[:, 2], 0.5)
    assert _area(poly) == pytest.approx(1.0)


def test_diagonal_plane_through_the_centre_is_a_regular_hexagon():
    n = np.ones(3) / np.sqrt(3)
    (poly,) = slicing.plane_polygons([0, 0, 0], [1, 1, 1], [0, 0, 0], n, [np.sqrt(3) / 2])
    assert len(poly) == 6
    assert np.allclose(poly @ n, np.sqrt(3) / 2)
    edges = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    assert np.allclose(edges, edges[0])  # ordered around the centre, convex


def test_planes_through_a_corner_and_outside_give_valid_or_empty_polygons():
    polys = slicing.plane_polygons([0, 0, 0], [1, 1, 1], [0, 0, 0], np.ones(3) / np.sqrt(3),
                                   [0.0, 1e-4, 5.0])
    assert len(polys[0]) == 0 or _area(polys[0]) < 1e-9
    assert len(polys[1]) == 3
    assert len(polys[2]) == 0


def test_planes_run_far_to_near_at_slab_midpoints():
    depths = slicing.plane_depths([0, 0, 0], [1, 1, 1], [0.5, 0.5, 3.0], [0, 0, -1], 0.25)
    assert np.allclose(depths, [2.875, 2.625, 2.375, 2.125])
    clipped = slicing.plane_depths([0, 0, 0], [1, 1, 1], [0.5, 0.5, 3.0], [0, 0, -1], 0.25, near_m=2.5)
    assert clipped.min() > 2.5 and len(clipped) == 2


def test_plane_count_follows_the_data_and_the_quality():
    fine, coarse = _grid(spacing=(1, 1, 1), shape=(20, 20, 20)), _grid(spacing=(4, 4, 4), shape=(10, 10, 10))
    cam_pos, view = np.array([0.01, 0.01, 0.5]), np.array([0.0, 0.0, -1.0])
    full_fine = slicing.plan([fine], cam_pos, view, 0.01, 2.0, "full")
    full_coarse = slicing.plan([coarse], cam_pos, view, 0.01, 2.0, "full")
    inter_fine = slicing.plan([fine], cam_pos, view, 0.01, 2.0, "interactive")
    assert full_fine.spacing_m == pytest.approx(1e-3)        # a plane per 1 mm voxel
    assert full_coarse.spacing_m == pytest.approx(4e-3)
    assert inter_fine.spacing_m == pytest.approx(2e-3)
    assert full_fine.planes == 19 and inter_fine.planes == 10
    # A box only a few voxels deep still gets MIN_PLANES planes (a thin cut).
    thin = slicing.plan([_grid(spacing=(4, 4, 4), shape=(3, 3, 3))], cam_pos, view, 0.01, 2.0, "full")
    assert thin.planes >= slicing.MIN_PLANES
    # The finest grid governs a fused study (PET coarser than CT).
    assert slicing.plan([fine, coarse], cam_pos, view, 0.01, 2.0, "full").spacing_m == pytest.approx(1e-3)


def test_plane_spacing_is_the_smallest_voxel_spacing_whatever_the_view():
    aniso = _grid(spacing=(1.0, 1.0, 5.0))
    q = slicing.Quality("t", 2.0, 1000, 1.0)
    along_z = slicing.plane_spacing_m([aniso], [0, 0, 1], q, 0.05)
    along_x = slicing.plane_spacing_m([aniso], [1, 0, 0], q, 0.05)
    oblique = slicing.plane_spacing_m([aniso], [0.6, 0.0, 0.8], q, 0.05)
    # Along the 5 mm axis too: half a millimetre, not one plane per 2.5 mm (which aliases
    # with slices nearly parallel to the planes into bands).
    assert along_x == along_z == oblique == pytest.approx(0.5e-3)
    capped = slicing.plane_spacing_m([aniso], [1, 0, 0], slicing.Quality("t", 2.0, 10, 1.0), 0.05)
    assert capped == pytest.approx(0.005)  # no more planes than the cap


def test_box_clip_and_slabs():
    from petct_fusion.addon.core.clipping import clip_box
    lo, hi = clip_box([0, 0, 0], [2, 4, 8], (0.25, 0.0, 0.5), (0.75, 1.0, 0.5))
    assert np.allclose(lo, [0.5, 0, 4]) and np.allclose(hi, [1.5, 4, 4])
    lo, hi = clip_box([0, 0, 0], [1, 1, 1], (0.8, 0, 0), (0.2, 1, 1))  # swapped ends
    assert np.allclose(lo, [0.2, 0, 0]) and np.allclose(hi, [0.8, 1, 1])
    cmin, cmax = slicing.slab_clip("coronal", 0.5, 0.1)
    assert cmin == pytest.approx((0, 0.45, 0)) and cmax == pytest.approx((1, 0.55, 1))
    with pytest.raises(ValueError):
        slicing.slab_clip("oblique")


@pytest.mark.parametrize("view, right", [("axial", [1, 0, 0]), ("coronal", [1, 0, 0]),
                                         ("sagittal", [0, 1, 0])])
def test_orthogonal_cameras_follow_the_radiological_convention(view, right):
    cam = slicing.orthogonal_camera([0, 0, 0], [0.2, 0.1, 0.3], view, 64, 64)
    m = cam.matrix_world
    assert np.allclose(m[:3, 0], right)              # patient left on the right; anterior left
    origins, dirs, near, far = cam.rays()
    assert np.allclose(dirs[0], slicing.ORTHO_VIEWS[view][1])
    # The whole box is in view: every corner projects inside the image.
    corners = np.array([[x, y, z] for x in (0, 0.2) for y in (0, 0.1) for z in (0, 0.3)])
    clip = (slicing.projection_matrix(cam) @ slicing.view_matrix(cam) @ np.c_[corners, np.ones(8)].T).T
    assert np.all(np.abs(clip[:, :3] / clip[:, 3:]) <= 1.0)


def test_camera_matrices_project_rays_back_onto_their_pixels():
    for kind in ("PERSP", "ORTHO"):
        m = np.array([[1, 0, 0, 0.1], [0, 0, -1, -0.6], [0, 1, 0, 0.05], [0, 0, 0, 1]], float)
        cam = CameraModel(m, 40, 30, kind, lens_mm=35, ortho_scale=0.4, shift_x=0.1, shift_y=-0.05,
                          clip_start=0.05, clip_end=3.0)
        origins, dirs, near, far = cam.rays()
        pts = origins + dirs * (near + 0.3)[:, None]
        clip = (slicing.projection_matrix(cam) @ slicing.view_matrix(cam)
                @ np.c_[pts, np.ones(len(pts))].T).T
        ndc = clip[:, :2] / clip[:, 3:4]
        px = (ndc[:, 0] + 1) / 2 * 40 - 0.5
        py = (1 - ndc[:, 1]) / 2 * 30 - 0.5
        jj, ii = np.meshgrid(np.arange(40), np.arange(30))
        assert np.allclose(px, jj.ravel(), atol=1e-6) and np.allclose(py, ii.ravel(), atol=1e-6)


def test_plan_of_an_empty_view_draws_nothing():
    g = _grid()
    plan = slicing.plan([g], [0, 0, -1.0], [0, 0, -1.0], 0.01, 2.0)  # box behind the camera
    assert plan.planes == 0 and len(plan.triangles) == 0


def test_vectorised_triangles_cover_the_same_area_as_the_polygons():
    n = np.array([0.3, -0.5, 0.8])
    n /= np.linalg.norm(n)
    depths = np.linspace(-0.2, 1.8, 57)
    polys = slicing.plane_polygons([0, 0, 0], [1, 0.5, 1.2], [0, 0, 0], n, depths)
    tris = slicing.plane_triangles([0, 0, 0], [1, 0.5, 1.2], [0, 0, 0], n, depths).reshape(-1, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum()
    assert area == pytest.approx(sum(_area(p) for p in polys if len(p)), rel=1e-5)


def test_fragment_budget_trades_planes_for_coverage():
    g = _grid(spacing=(1, 1, 1), shape=(40, 40, 40))
    cam_pos, view = np.array([0.02, 0.02, 0.5]), np.array([0.0, 0.0, -1.0])
    q = slicing.Quality("budget", 1.0, 1000, 1.0, max_fragments=100_000)
    few_pixels = slicing.plan([g], cam_pos, view, 0.01, 2.0, q, pixels=1_000)
    many_pixels = slicing.plan([g], cam_pos, view, 0.01, 2.0, q, pixels=10_000)
    assert few_pixels.planes == 39 and many_pixels.planes == 10  # 39 mm deep box
    cam = CameraModel(np.array([[1, 0, 0, 0.02], [0, 1, 0, 0.02], [0, 0, 1, 0.5], [0, 0, 0, 1.0]]),
                      100, 100, "ORTHO", ortho_scale=0.08, clip_start=0.01, clip_end=2)
    vp = slicing.projection_matrix(cam) @ slicing.view_matrix(cam)
    assert slicing.covered_pixels([0, 0, 0], [0.04, 0.04, 0.04], vp, 100, 100) == pytest.approx(2500)
