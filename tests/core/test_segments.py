"""Segmentations (RTSTRUCT, DICOM SEG, label maps) as mask grids, and VOI measurements:
checked on the IBSI study's real GTV (RTSTRUCT against its NIfTI mask, SEGs
written with highdicom from that mask), against SimpleITK on the same voxels, and on
synthetic shapes of known volume."""
import json
import os

import numpy as np
import pytest

from conftest import shared_data_path
from petct_fusion.addon.core import segments, voi
from petct_fusion.addon.core.dicom_read import short_hash
from petct_fusion.addon.core.errors import InputError
from petct_fusion.addon.core.grid import Grid, scaled_affine

FRAME_UID = "1.2.826.0.1.3680043.8.498.1"
IBSI = ("ibsi_sts001_petct_mr",)


# --- helpers -------------------------------------------------------------------------------

def image_grid(shape=(64, 64, 40), spacing_mm=(1.0, 1.0, 2.0), origin_mm=(-32.0, -32.0, -40.0), frame=FRAME_UID):
    return Grid(np.zeros(shape, np.float32), scaled_affine(spacing_mm, origin_mm), "ct", "HU", -1000.0, -975.0,
                {"frame_of_reference_hash": short_hash(frame)})


def circle(centre_mm, radius_mm, z_mm, n=96):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([centre_mm[0] + radius_mm * np.cos(t), centre_mm[1] + radius_mm * np.sin(t),
                     np.full(n, z_mm)], axis=1)


def write_rtstruct(path, rois, frame=FRAME_UID):
    """A minimal RTSTRUCT: rois = [(name, [contour (n, 3) mm, ...]), ...]."""
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.481.3"
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID, ds.SOPInstanceUID = meta.MediaStorageSOPClassUID, meta.MediaStorageSOPInstanceUID
    ds.Modality = "RTSTRUCT"
    ref = Dataset()
    ref.FrameOfReferenceUID = frame
    ds.ReferencedFrameOfReferenceSequence = [ref]
    ds.StructureSetROISequence, ds.ROIContourSequence = [], []
    for n, (name, contours) in enumerate(rois, start=1):
        roi = Dataset()
        roi.ROINumber, roi.ROIName, roi.ReferencedFrameOfReferenceUID = n, name, frame
        ds.StructureSetROISequence.append(roi)
        rc = Dataset()
        rc.ReferencedROINumber = n
        rc.ROIDisplayColor = [255, 0, 0]
        rc.ContourSequence = []
        for pts in contours:
            c = Dataset()
            c.ContourGeometricType = "CLOSED_PLANAR"
            c.NumberOfContourPoints = len(pts)
            c.ContourData = [float(v) for v in np.asarray(pts).ravel()]
            rc.ContourSequence.append(c)
        ds.ROIContourSequence.append(rc)
    ds.save_as(str(path), enforce_file_format=True)
    return str(path)


def sphere_contours(image, centre_mm, radius_mm, every=1):
    z_values = image.index_to_world(np.array([[0, 0, k] for k in range(image.shape[2])]))[:, 2] * 1e3
    return [circle(centre_mm, np.sqrt(radius_mm ** 2 - (z - centre_mm[2]) ** 2), z)
            for n, z in enumerate(z_values) if abs(z - centre_mm[2]) < radius_mm and n % every == 0]


def dice(a, b):
    return 2.0 * (a & b).sum() / (a.sum() + b.sum())


# --- rasterisation ----------------------------------------------------------------------------

def test_even_odd_fill_makes_holes_and_adds_separate_contours():
    square = lambda x0, y0, s: np.array([[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]], float)
    ring = segments.fill_even_odd([square(-0.5, -0.5, 20), square(4.5, 4.5, 10)], (30, 30))
    assert ring.sum() == 20 * 20 - 10 * 10
    assert not ring[10, 10] and ring[2, 2]
    two = segments.fill_even_odd([square(-0.5, -0.5, 5), square(19.5, 19.5, 5)], (30, 30))
    assert two.sum() == 50
    # Vertices exactly on a row of voxel centres: each crossed once (half-open rule, a centre
    # on the left edge is in, on the right edge out), so no row flips to its outside.
    diamond = np.array([[10, 0], [20, 10], [10, 20], [0, 10]], float)
    filled = segments.fill_even_odd([diamond], (21, 21))
    assert filled[:, 10].sum() == 20
    assert abs(int(filled.sum()) - 200) <= 21          # the diamond's area, one edge's worth


def test_rtstruct_sphere_has_its_volume_and_centre(tmp_path):
    image = image_grid()
    centre, radius = (3.0, -2.0, -4.0), 15.0
    path = write_rtstruct(tmp_path / "rs.dcm", [("ball", sphere_contours(image, centre, radius))])
    (seg,), notes = segments.load_segmentation(path, image)
    exact_ml = 4 / 3 * np.pi * radius ** 3 / 1e3
    # Voxelisation error of a 2 mm slice stack: within 3% here.
    assert seg.volume_ml == pytest.approx(exact_ml, rel=0.03)
    assert np.allclose(segments.centroid_mm(seg.mask), centre, atol=0.3)
    assert seg.name == "ball" and seg.source == "RTSTRUCT"


def test_rtstruct_on_every_other_slice_and_between_slices(tmp_path):
    image = image_grid()
    full = write_rtstruct(tmp_path / "full.dcm", [("b", sphere_contours(image, (0, 0, -4), 15))])
    sparse = write_rtstruct(tmp_path / "sparse.dcm", [("b", sphere_contours(image, (0, 0, -4), 15, every=2))])
    (a,), _ = segments.load_segmentation(full, image)
    (b,), _ = segments.load_segmentation(sparse, image)
    # Contours on every other slice fill the slices between: the same volume within a slice's worth.
    assert b.volume_ml == pytest.approx(a.volume_ml, rel=0.08)
    # Contour planes half-way between image slices go to the nearest slice, with a note.
    between = [c + np.array([0, 0, 1.0]) for c in sphere_contours(image, (0, 0, -4), 15)]
    path = write_rtstruct(tmp_path / "between.dcm", [("b", between)])
    (c,), notes = segments.load_segmentation(path, image)
    assert any("between image slices" in n for n in notes)
    assert c.volume_ml == pytest.approx(a.volume_ml, rel=0.08)


def test_rtstruct_hole_and_two_contours_on_a_slice(tmp_path):
    image = image_grid()
    zs = image.index_to_world(np.array([[0, 0, k] for k in range(10, 20)]))[:, 2] * 1e3
    annulus = [c for z in zs for c in (circle((0, 0), 12, z), circle((0, 0), 6, z))]
    two = [c for z in zs for c in (circle((-18, 0), 8.3, z), circle((18, 0), 8.3, z))]
    path = write_rtstruct(tmp_path / "rs.dcm", [("ring", annulus), ("pair", two)])
    (ring, pair), _ = segments.load_segmentation(path, image)
    area_ring = np.pi * (12 ** 2 - 6 ** 2)
    assert ring.voxels == pytest.approx(10 * area_ring, rel=0.05)
    centre = image.world_to_index(np.array([[0, 0, zs[5] * 1e-3]]))[0].round().astype(int)
    on_image = voi.voi_mask(image, ring.mask)
    assert not on_image[tuple(centre)]                         # the hole stays empty
    assert pair.voxels == pytest.approx(10 * 2 * np.pi * 8.3 ** 2, rel=0.05)


@pytest.mark.parametrize("case", ["frame", "empty", "outside", "oblique", "not_rtstruct"])
def test_bad_rtstruct_is_refused_clearly(tmp_path, case):
    image = image_grid()
    contours = sphere_contours(image, (0, 0, -4), 10)
    if case == "frame":
        path = write_rtstruct(tmp_path / "rs.dcm", [("b", contours)], frame="1.2.3.4.999")
        expect = "FrameOfReferenceUID"
    elif case == "empty":
        path = write_rtstruct(tmp_path / "rs.dcm", [("b", [])])
        expect = "no ROI with closed contours"
    elif case == "outside":
        path = write_rtstruct(tmp_path / "rs.dcm", [("b", [c + np.array([0, 0, 500.0]) for c in contours])])
        expect = "outside the image"
    elif case == "oblique":
        tilted = [c + np.stack([np.zeros(len(c)), np.zeros(len(c)), c[:, 0] * 0.2], 1) for c in contours]
        path = write_rtstruct(tmp_path / "rs.dcm", [("b", tilted)])
        expect = "one slice plane"
    else:
        path = str(tmp_path / "junk.dcm")
        open(path, "wb").write(b"not dicom at all")
        expect = "no segmentation"
    with pytest.raises(InputError, match=expect):
        segments.load_segmentation(path, image)


# --- label maps --------------------------------------------------------------------------------

def test_label_map_with_names_and_several_labels(tmp_path):
    import nibabel as nib
    image = image_grid()
    labels = np.zeros(image.shape, np.int16)
    labels[10:20, 10:20, 5:10] = 1        # 500 voxels of 2 mm^3: 1.0 ml
    labels[30:40, 30:35, 20:30] = 3       # 500 voxels
    affine_ras = np.diag([-1.0, -1.0, 1.0, 1.0]) @ (image.affine * np.array([[1e3], [1e3], [1e3], [1]]))
    path = str(tmp_path / "labels.nii.gz")
    nib.save(nib.Nifti1Image(labels, affine_ras), path)
    with open(tmp_path / "labels.json", "w") as f:
        json.dump({"1": "liver", "3": {"name": "spleen", "colour": [0.2, 0.3, 0.9]}}, f)
    segs, _ = segments.load_segmentation(path, image)
    assert [(s.name, s.label) for s in segs] == [("liver", 1), ("spleen", 3)]
    assert [s.volume_ml for s in segs] == pytest.approx([1.0, 1.0])
    assert segs[1].colour == pytest.approx((0.2, 0.3, 0.9))
    # The crop keeps the lattice: the mask lands on the same image voxels.
    assert voi.voi_mask(image, segs[0].mask).sum() == 500
    assert np.array_equal(np.argwhere(voi.voi_mask(image, segs[0].mask)).min(0), [10, 10, 5])


def test_bad_label_maps_are_refused(tmp_path):
    import nibabel as nib
    image = image_grid()
    frac = np.zeros(image.shape, np.float32)
    frac[5:9, 5:9, 5:9] = 0.4
    nib.save(nib.Nifti1Image(frac, np.eye(4)), str(tmp_path / "frac.nii"))
    with pytest.raises(InputError, match="non-integer"):
        segments.load_segmentation(str(tmp_path / "frac.nii"), image)
    far = np.eye(4)
    far[:3, 3] = 5000.0
    nib.save(nib.Nifti1Image(np.ones((4, 4, 4), np.uint8), far), str(tmp_path / "far.nii"))
    with pytest.raises(InputError, match="outside the image"):
        segments.load_segmentation(str(tmp_path / "far.nii"), image)
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4), np.uint8), np.eye(4)), str(tmp_path / "none.nii"))
    with pytest.raises(InputError, match="no labelled voxel"):
        segments.load_segmentation(str(tmp_path / "none.nii"), image)


# --- the real GTV --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ibsi():
    from petct_fusion.addon.core import loaders
    root = shared_data_path(*IBSI)
    ct, _ = loaders.load_volume(os.path.join(root, "dicom", "CT", "image"), "ct")
    pet, _ = loaders.load_volume(os.path.join(root, "dicom", "PET", "image"), "pet")
    return root, ct, pet


@pytest.mark.parametrize("modality", ["CT", "PET"])
def test_rtstruct_agrees_with_the_nifti_mask(ibsi, modality):
    """The GTV drawn as contours and the voxel mask MIRP made from them: Dice and centroid."""
    root, ct, pet = ibsi
    image = ct if modality == "CT" else pet
    (rt,), _ = segments.load_segmentation(os.path.join(root, "dicom", modality, "mask", "RS.dcm"), image)
    (nii,), _ = segments.load_segmentation(os.path.join(root, "nifti", f"{modality}_mask.nii.gz"), image)
    a, b = voi.voi_mask(image, rt.mask), voi.voi_mask(image, nii.mask)
    assert dice(a, b) >= 0.99          # measured: 1.0 on both lattices
    assert np.abs(segments.centroid_mm(rt.mask) - segments.centroid_mm(nii.mask)).max() < 0.05


def test_measurements_match_simpleitk_on_the_same_voxels(ibsi):
    """SUVmax/mean/sd, volume and HU statistics against SimpleITK's LabelStatisticsImageFilter
    on the NIfTI images and masks: float precision."""
    sitk = pytest.importorskip("SimpleITK")
    from petct_fusion.addon.core import volume_files
    root = ibsi[0]
    nifti = os.path.join(root, "nifti")
    pet, _ = volume_files.load_nifti(os.path.join(nifti, "PET_image.nii.gz"), "pet")
    ct, _ = volume_files.load_nifti(os.path.join(nifti, "CT_image.nii.gz"), "ct")
    (pet_seg,), _ = segments.load_segmentation(os.path.join(nifti, "PET_mask.nii.gz"), pet)
    (ct_seg,), _ = segments.load_segmentation(os.path.join(nifti, "CT_mask.nii.gz"), ct)
    ours_pet = voi.measure(pet_seg, pet, None)
    ours_ct = voi.measure(ct_seg, None, ct)

    def sitk_stats(image_name, mask_name):
        img = sitk.ReadImage(os.path.join(nifti, image_name), sitk.sitkFloat64)
        mask = sitk.ReadImage(os.path.join(nifti, mask_name), sitk.sitkUInt8)
        f = sitk.LabelStatisticsImageFilter()
        f.Execute(img, mask)
        shape = sitk.LabelShapeStatisticsImageFilter()
        shape.Execute(mask)
        n = f.GetCount(1)
        return {"max": f.GetMaximum(1), "min": f.GetMinimum(1), "mean": f.GetMean(1), "n": n,
                "sd": f.GetSigma(1) * np.sqrt((n - 1) / n),   # SimpleITK's sigma divides by n - 1
                "ml": shape.GetPhysicalSize(1) / 1e3, "centroid": np.array(shape.GetCentroid(1))}
    s = sitk_stats("PET_image.nii.gz", "PET_mask.nii.gz")
    assert ours_pet["pet_voxels"] == s["n"]
    assert ours_pet["suv_max"] == pytest.approx(s["max"], rel=1e-6)
    assert ours_pet["suv_mean"] == pytest.approx(s["mean"], rel=1e-6)
    assert ours_pet["suv_sd"] == pytest.approx(s["sd"], rel=1e-6)
    assert ours_pet["volume_ml"] == pytest.approx(s["ml"], rel=1e-6)
    # SimpleITK's centroid is in its LPS physical space, as ours.
    assert np.allclose(ours_pet["centroid_mm"], s["centroid"], atol=0.01)
    c = sitk_stats("CT_image.nii.gz", "CT_mask.nii.gz")
    assert (ours_ct["hu_min"], ours_ct["hu_max"]) == pytest.approx((c["min"], c["max"]), rel=1e-6)
    assert ours_ct["hu_mean"] == pytest.approx(c["mean"], rel=1e-6)
    assert ours_ct["volume_ml"] == pytest.approx(c["ml"], rel=1e-6)


def test_a_ct_lattice_mask_measures_pet_by_lookup(ibsi):
    """The RTSTRUCT rasterised on the CT measures the PET through a nearest-voxel lookup of the
    mask (the PET is not resampled): close to the PET's own mask."""
    root, ct, pet = ibsi
    (on_ct,), _ = segments.load_segmentation(os.path.join(root, "dicom", "CT", "mask", "RS.dcm"), ct)
    (on_pet,), _ = segments.load_segmentation(os.path.join(root, "dicom", "PET", "mask", "RS.dcm"), pet)
    a, b = voi.measure(on_ct, pet, ct), voi.measure(on_pet, pet, ct)
    assert dice(voi.voi_mask(pet, on_ct.mask), voi.voi_mask(pet, on_pet.mask)) > 0.97
    assert a["suv_max"] == pytest.approx(b["suv_max"], rel=1e-6)
    assert a["suv_mean"] == pytest.approx(b["suv_mean"], rel=0.01)


# --- SUVpeak, MTV, TLG on synthetic uptake ---------------------------------------------------

def pet_grid(values, spacing_mm=(2.0, 2.0, 2.0)):
    return Grid(values, scaled_affine(spacing_mm, (0, 0, 0)), "pet", "SUVbw", 0.0, 0.05, {})


def box_segment(grid, lo, hi):
    m = np.zeros(grid.shape, np.float32)
    m[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = 1.0
    return segments.Segment("box", segments.mask_grid(m, grid.affine, "box", (1, 0, 0), "label map", 1),
                            (1, 0, 0), "label map", 1)


def test_suvpeak_sphere_is_one_millilitre_and_exact_on_linear_uptake():
    pet = pet_grid(np.zeros((40, 40, 40), np.float32), (2.0, 2.5, 3.0))
    offsets, weights = voi.sphere_kernel(pet)
    # The sphere's volume from its unnormalised partial-voxel weights: 1 ml within 1%.
    sub = voi.SUBSAMPLES
    axes = pet.affine[:3, :3] * 1e3
    s = (np.arange(sub) + 0.5) / sub - 0.5
    pts = (offsets[:, None, :] + np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(1, -1, 3)) @ axes.T
    volume_ml = (np.linalg.norm(pts, axis=-1) <= voi.SUVPEAK_RADIUS_MM).mean(1).sum() * segments.voxel_volume_ml(pet)
    assert volume_ml == pytest.approx(1.0, rel=0.01)
    assert weights.sum() == pytest.approx(1.0)
    # Uptake rising linearly along x: a symmetric sphere's mean is its centre's value, so
    # SUVpeak is the value at the hottest VOI voxel whose sphere lies inside the image.
    x = np.arange(40, dtype=np.float32)[:, None, None]
    pet.values = np.broadcast_to(1.0 + 0.1 * x, pet.shape).astype(np.float32).copy()
    seg = box_segment(pet, (10, 10, 10), (20, 20, 20))
    record = voi.measure(seg, pet, None)
    assert record["suv_peak"] == pytest.approx(1.0 + 0.1 * 19, rel=1e-5)
    assert record["suv_max"] == pytest.approx(1.0 + 0.1 * 19, rel=1e-6)


def test_mtv_and_tlg_count_the_voxels_above_the_thresholds():
    values = np.full((30, 30, 30), 1.0, np.float32)
    values[10:14, 10:14, 10:14] = 10.0      # 64 voxels of SUV 10
    values[14:16, 10:14, 10:14] = 3.0       # 32 voxels of SUV 3
    pet = pet_grid(values)                  # 8 ul voxels: 0.008 ml
    seg = box_segment(pet, (5, 5, 5), (25, 25, 25))
    r = voi.measure(seg, pet, None)
    assert r["mtv_abs_ml"] == pytest.approx(96 * 0.008)       # SUV >= 2.5: both hot parts
    assert r["tlg_abs"] == pytest.approx((64 * 10 + 32 * 3) / 96 * 96 * 0.008)
    assert r["mtv_rel_ml"] == pytest.approx(64 * 0.008)       # >= 41% of 10: the SUV-10 cube only
    assert r["tlg_rel"] == pytest.approx(10 * 64 * 0.008)
    assert r["suv_max"] == 10.0 and r["volume_ml"] == pytest.approx(20 ** 3 * 0.008)
    # SUVpeak: the 1 ml sphere (radius 6.2 mm = 3.1 voxels) is larger than the 8 mm hot cube.
    assert 3.0 < r["suv_peak"] < 10.0


# --- DICOM SEG written with highdicom from the real mask ----------------------------------

def _highdicom_seg(root, modality, kind, tmp_path):
    hd = pytest.importorskip("highdicom")
    import nibabel as nib
    import pydicom
    from pydicom.sr.codedict import codes
    folder = os.path.join(root, "dicom", modality, "image")
    sources = sorted((pydicom.dcmread(os.path.join(folder, f)) for f in os.listdir(folder)),
                     key=lambda d: float(d.ImagePositionPatient[2]))
    mask = np.asarray(nib.load(os.path.join(root, "nifti", f"{modality}_mask.nii.gz")).dataobj) > 0.5
    # NIfTI [i, j, k] (RAS, same lattice as the DICOM here) -> frames [k, row j, column i].
    frames = np.transpose(mask, (2, 1, 0))
    if kind == "FRACTIONAL":
        frames = frames.astype(np.float32) * 0.8
    desc = hd.seg.SegmentDescription(
        segment_number=1, segment_label="GTV from NIfTI", segmented_property_category=codes.SCT.Tissue,
        segmented_property_type=codes.SCT.Tissue, algorithm_type=hd.seg.SegmentAlgorithmTypeValues.MANUAL)
    seg = hd.seg.Segmentation(
        source_images=sources, pixel_array=frames.astype(np.float32 if kind == "FRACTIONAL" else np.uint8),
        segmentation_type=getattr(hd.seg.SegmentationTypeValues, kind), segment_descriptions=[desc],
        series_instance_uid=hd.UID(), series_number=100, sop_instance_uid=hd.UID(), instance_number=1,
        manufacturer="test", manufacturer_model_name="test", software_versions="0", device_serial_number="0",
        max_fractional_value=255)
    path = str(tmp_path / f"seg_{modality}_{kind}.dcm")
    seg.save_as(path)
    return path, mask


@pytest.mark.parametrize("modality,kind", [("PET", "BINARY"), ("CT", "BINARY"), ("PET", "FRACTIONAL")])
def test_dicom_seg_lands_on_the_voxels_of_its_source_mask(ibsi, tmp_path, modality, kind):
    root, ct, pet = ibsi
    image = ct if modality == "CT" else pet
    path, mask = _highdicom_seg(root, modality, kind, tmp_path)
    (seg,), notes = segments.load_segmentation(path, image)
    assert seg.name == "GTV from NIfTI" and seg.source == "SEG"
    on_image = voi.voi_mask(image, seg.mask)
    # The SEG keeps its own lattice; here it is the image's, so the voxels are the mask's.
    (nii,), _ = segments.load_segmentation(os.path.join(root, "nifti", f"{modality}_mask.nii.gz"), image)
    assert dice(on_image, voi.voi_mask(image, nii.mask)) == 1.0
    if kind == "FRACTIONAL":
        assert seg.mask.values.max() == pytest.approx(0.8, abs=1 / 255)


def test_seg_from_another_frame_of_reference_is_refused(ibsi, tmp_path):
    root, ct, pet = ibsi
    path, _ = _highdicom_seg(root, "PET", "BINARY", tmp_path)
    other = Grid(pet.values, pet.affine, "pet", "SUVbw", 0.0, 0.05, {"frame_of_reference_hash": "0123456789ab"})
    with pytest.raises(InputError, match="FrameOfReferenceUID"):
        segments.load_segmentation(path, other)


# --- the value probe ------------------------------------------------------------------------

def test_probe_reports_the_first_visible_sample_and_the_suv_maximum():
    """Along one ray through a CT cube (400 HU, made visible by its spike) and a PET line whose
    hottest voxel sits behind the cube's front face: both points at the right depth and values."""
    from conftest import front_ortho_camera
    from petct_fusion.addon.core import probe
    from petct_fusion.addon.core.presets import default_params
    ct_values = np.full((40, 40, 40), -1000.0, np.float32)
    ct_values[10:30, 10:30, 10:30] = 400.0
    ct = Grid(ct_values, scaled_affine((2.0, 2.0, 2.0), (-40.0, -40.0, -40.0)), "ct", "HU", -1000.0, -975.0)
    pet_values = np.zeros((20, 20, 20), np.float32)
    pet_values[10, 8:16, 10] = np.linspace(1.0, 3.0, 8)          # y = -8 to 20 mm, inside the cube
    pet_values[10, 12, 10] = 9.0
    pet = Grid(pet_values, scaled_affine((4.0, 4.0, 4.0), (-40.0, -40.0, -40.0)), "pet", "SUVbw", 0.0, 0.05)
    params = default_params()
    params.styles["ct"].spike.centre, params.styles["ct"].spike.left_width, params.styles["ct"].spike.right_width = 400.0, 50.0, 50.0
    params.styles["ct"].spike.alpha_max = 0.5
    cam = front_ortho_camera(33, 33, 0.1)          # looks along +y (anterior to posterior)
    scene_masks = {"line": Grid((pet_values > 0).astype(np.float32), pet.affine, "seg", "fraction", 0.0, 1e-6)}
    record = probe.probe_pixel(cam, 16, 16, {"ct": ct, "pet": pet}, params, masks=scene_masks)
    first, hottest = record["first_visible"], record["max_suv"]
    # The cube's front face (voxel centres y = -20 mm, trilinear edge half a voxel before).
    assert -23.0 < first["position_mm"][1] < -19.0 and first["hu"] > 0
    # Sampled at the reference's quarter-voxel steps, trilinear: the peak within one step of 9.
    assert 8.0 < hottest["suv"] <= 9.0
    assert hottest["position_mm"][1] == pytest.approx(8.0, abs=0.5)      # voxel 12 of the PET: -40 + 48 mm
    assert hottest["segments"] == ["line"] and first["segments"] == []
    assert probe.probe_pixel(cam, 0, 0, {"ct": ct, "pet": pet}, params) == {"hit": False}   # 50 mm off
    with pytest.raises(ValueError, match="outside"):
        probe.probe_pixel(cam, 40, 0, {"ct": ct, "pet": pet}, params)


def test_probe_finds_the_first_visible_sample_by_the_shares_every_renderer_draws():
    """With an MR weighted in, the fused opacity is each modality's opacity times its share
    (SPEC 5 over three modalities). An MR slab in front of a CT cube, made visible by its
    spike: the first visible sample is the MR's front face where the MR has a share, the CT's
    where it has none. The old two-modality fusion ignored the MR and always found the CT."""
    from conftest import front_ortho_camera
    from petct_fusion.addon.core import probe
    from petct_fusion.addon.core.presets import default_params
    from petct_fusion.addon.core.transfer import ModalityStyle, SpikeTF
    ct_values = np.full((40, 40, 40), -1000.0, np.float32)
    ct_values[10:30, 10:30, 10:30] = 400.0                     # y from -20 mm
    ct = Grid(ct_values, scaled_affine((2.0, 2.0, 2.0), (-40.0, -40.0, -40.0)), "ct", "HU", -1000.0, -975.0)
    mr_values = np.zeros((40, 40, 40), np.float32)
    mr_values[:, 4:8, :] = 500.0                                # y from -32 to -26 mm
    mr = Grid(mr_values, scaled_affine((2.0, 2.0, 2.0), (-40.0, -40.0, -40.0)), "mr", "a.u.", 0.0, 1.0)
    params = default_params()
    params.styles["ct"].spike.centre, params.styles["ct"].spike.left_width, params.styles["ct"].spike.right_width = 400.0, 50.0, 50.0
    params.styles["ct"].spike.alpha_max = 0.5
    params.styles["mr"] = ModalityStyle(SpikeTF(500.0, 50.0, 50.0, 0.0, 0.5), "grayscale", 0.0, 1000.0)
    cam = front_ortho_camera(33, 33, 0.1)
    grids = {"ct": ct, "mr": mr}
    params.mr_weight = 0.5
    with_mr = probe.probe_pixel(cam, 16, 16, grids, params)["first_visible"]
    params.mr_weight = 0.0
    without_mr = probe.probe_pixel(cam, 16, 16, grids, params)["first_visible"]
    assert -34.0 < with_mr["position_mm"][1] < -30.0 and with_mr["mr"] > 0
    assert -23.0 < without_mr["position_mm"][1] < -19.0


def test_placed_sphere_and_box_vois_have_their_volumes():
    image = image_grid(spacing_mm=(1.5, 1.5, 2.0))
    ball = segments.sphere_segment(image, (2.0, -3.0, -10.0), 12.0, "ball")
    assert ball.volume_ml == pytest.approx(4 / 3 * np.pi * 12.0 ** 3 / 1e3, rel=0.02)
    assert np.allclose(segments.centroid_mm(ball.mask), (2.0, -3.0, -10.0), atol=0.2)
    # Partial voxels at the edge: the fractions sum to the exact volume within 0.5%.
    fraction_ml = float(ball.mask.values.sum()) * segments.voxel_volume_ml(image)
    assert fraction_ml == pytest.approx(4 / 3 * np.pi * 12.0 ** 3 / 1e3, rel=0.005)
    box = segments.box_segment(image, (-10.25, -10.25, -21.0), (9.25, 9.25, 1.0), "box")
    assert box.voxels == 13 * 13 * 11
    with pytest.raises(InputError, match="outside the image"):
        segments.sphere_segment(image, (500.0, 0.0, 0.0), 5.0)


def test_suvpeak_by_fft_equals_the_direct_sum_at_the_image_edge():
    """The FFT convolution against the plain sum over the sphere's voxels, with the VOI at the
    image's corner (the sphere cut by the edge and renormalised)."""
    rng = np.random.default_rng(3)
    pet = pet_grid(rng.gamma(2.0, 1.0, (24, 20, 18)).astype(np.float32), (2.0, 2.5, 3.0))
    voi_mask = np.zeros(pet.shape, bool)
    voi_mask[:6, :5, :4] = True
    voi_mask[15:19, 10:14, 8:12] = True
    offsets, weights = voi.sphere_kernel(pet)
    best = -np.inf
    for c in np.argwhere(voi_mask):
        q = c + offsets
        ok = np.all((q >= 0) & (q < np.array(pet.shape)), axis=1)
        best = max(best, float((weights[ok] * pet.values[tuple(q[ok].T)]).sum() / weights[ok].sum()))
    peak, _ = voi.suv_peak(pet.values, voi_mask, pet)
    assert peak == pytest.approx(best, rel=1e-9)
