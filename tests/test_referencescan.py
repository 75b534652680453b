"""A scan of the printed part registered by ICP and used as the reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from depthfix.bundle import load_bundle
from depthfix.errors import DepthfixError
from depthfix.evaluator import signed_distances
from depthfix.evaluator.references.scan import printed_part_labels, read_scan, register_scan
from depthfix.limits import Limits

OFFSET_MM = 0.005  # the residual of a scan offset by 0.1 mm
POSE_MM, POSE_DEG = 0.005, 0.01

def _part(bundle):
    sel = np.isin(bundle.face_labels, printed_part_labels(bundle))
    part = bundle.reference.submesh([np.flatnonzero(sel)], append=True, repair=False)
    part.merge_vertices()  # reference.ply splits vertices at label seams; a scanned part is one closed surface
    return part


def _offset(mesh, d):
    """Move every face of a closed mesh d along its normal: each vertex solves n_f . delta = d for its faces."""
    out = mesh.vertices.copy()
    normals = mesh.face_normals
    for v, faces in enumerate(mesh.vertex_faces):
        delta, *_ = np.linalg.lstsq(normals[faces[faces >= 0]], np.full(int((faces >= 0).sum()), d), rcond=1e-6)
        out[v] += delta
    m = mesh.copy()
    m.vertices = out
    return m


def _rigid(angles_deg, shift):
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", angles_deg, degrees=True).as_matrix()
    t[:3, 3] = shift
    return t


def _pose_error(m):
    return float(np.abs(m[:3, 3]).max()), math.degrees(Rotation.from_matrix(m[:3, :3]).magnitude())


@pytest.fixture(scope="module")
def cylinders(vertical_cylinders_bundle):
    return load_bundle(vertical_cylinders_bundle)


@pytest.mark.parametrize("angles", [(3.0, -2.0, 5.0), pytest.param((20.0, 160.0, -40.0), marks=pytest.mark.slow)])
def test_a_moved_scan_registers_exactly(cylinders, angles):
    move = _rigid(angles, [1.5, -20.0, 70.0])
    scan = _part(cylinders)
    scan.apply_transform(move)
    s = register_scan(scan, cylinders)
    dt, dr = _pose_error(s.transform @ move)
    print(f"{angles}: {s.coarse}, {s.iterations} steps, residual {s.residual_rms_mm:.2e} mm, pose {dt:.1e} mm "
          f"{dr:.1e} deg")
    assert dt < 1e-6 and dr < 1e-6 and s.residual_rms_mm < 1e-6
    part_labels = cylinders.face_labels[np.isin(cylinders.face_labels, printed_part_labels(cylinders))]
    np.testing.assert_array_equal(s.mesh.face_attributes["feature"], part_labels)  # each face finds itself


def test_a_scan_0_1_mm_proud_gives_a_0_1_mm_residual_and_becomes_the_reference(tmp_path, cylinders):
    scan = _offset(_part(cylinders), 0.1)
    move = _rigid((3.0, -2.0, 5.0), [1.5, -2.0, 0.7])
    scan.apply_transform(move)
    path = tmp_path / "scan.stl"
    scan.export(path)
    s = register_scan(read_scan(path), cylinders, source=path)
    dt, dr = _pose_error(s.transform @ move)
    print(f"offset scan: residual rms {s.residual_rms_mm:.4f}, mean {s.residual_mean_mm:+.4f} mm; pose {dt:.4f} mm "
          f"{dr:.4f} deg")
    np.testing.assert_allclose(s.residual_rms_mm, 0.1, atol=OFFSET_MM)
    np.testing.assert_allclose(s.residual_mean_mm, 0.1, atol=OFFSET_MM)
    assert dt < POSE_MM and dr < POSE_DEG
    assert s.to_json()["sha256"] and s.source == str(path)
    mesh, labels = s.reference_mesh(cylinders)
    assert len(labels) == len(mesh.faces) == (len(cylinders.reference.faces) - len(_part(cylinders).faces)
                                              + len(s.mesh.faces))
    # a point on the nominal cylinder surface now lies 0.1 mm inside the reference
    f = next(f for f in cylinders.features if f.label == "cyl-r6")
    on_nominal = np.asarray(f.params["center_mm"]) + np.array([0.0, 10.0, 6.0])
    d = signed_distances(on_nominal[None], mesh, labels)
    np.testing.assert_allclose(d.signed_mm, -0.1, atol=OFFSET_MM)
    assert d.label[0] == f.face_label


def test_features_printed_off_nominal_do_not_move_the_pose(cylinders):
    """A print's features 0.3 mm proud and 0.2 mm to the side: the pose comes from the datum (the plate) alone."""
    sel = np.isin(cylinders.face_labels, printed_part_labels(cylinders))
    scan = cylinders.reference.submesh([np.flatnonzero(sel)], append=True, repair=False)  # split at label seams
    labels = cylinders.face_labels[sel]
    on_feature = np.unique(scan.faces[labels != cylinders.parts["pattern-plate"]])
    v = scan.vertices.copy()
    v[on_feature] += [0.2, 0.0, 0.3]
    scan.vertices = v
    s = register_scan(scan, cylinders)
    dt, dr = _pose_error(s.transform)
    print(f"features moved: pose {dt:.1e} mm {dr:.1e} deg; residual rms {s.residual_rms_mm:.4f} mm, datum "
          f"{s.datum_rms_mm:.1e} mm over {s.datum_samples} of {s.samples} samples")
    assert dt < 1e-6 and dr < 1e-6 and s.datum_rms_mm < 1e-6
    assert s.residual_rms_mm > 0.05 and s.datum_samples > s.samples / 4
    assert s.to_json()["datum_samples"] == s.datum_samples


@pytest.mark.slow
def test_a_scan_of_another_part_does_not_register(spheres_bundle, cylinders):
    with pytest.raises(DepthfixError, match=r"does not register to fixture 'vertical-cylinders': residual RMS "
                                            r"\d+\.\d+ mm after ICP exceeds 0.5 mm"):
        register_scan(_part(load_bundle(spheres_bundle)), cylinders)


def test_scan_files_are_checked_before_they_are_loaded(tmp_path, cylinders):
    with pytest.raises(DepthfixError, match="not found"):
        read_scan(tmp_path / "none.stl")
    (tmp_path / "scan.obj").write_text("v 0 0 0\n", encoding="utf-8")
    with pytest.raises(DepthfixError, match=r"must be an \.stl or \.ply"):
        read_scan(tmp_path / "scan.obj")
    part = _part(cylinders)
    part.export(tmp_path / "part.stl")
    data = (tmp_path / "part.stl").read_bytes()
    (tmp_path / "cut.stl").write_bytes(data[:-50])
    with pytest.raises(DepthfixError, match="header declares"):
        read_scan(tmp_path / "cut.stl")
    with pytest.raises(DepthfixError, match="at most 10 triangles"):
        read_scan(tmp_path / "part.stl", Limits(max_mesh_triangles=10))
    trimesh.PointCloud(part.vertices).export(tmp_path / "cloud.ply")
    with pytest.raises(DepthfixError, match="has no faces"):
        read_scan(tmp_path / "cloud.ply")
    mesh = read_scan(tmp_path / "part.stl")
    np.testing.assert_allclose(mesh.area, part.area, rtol=1e-6)


def _half(part):
    c = part.triangles_center
    return part.submesh([np.flatnonzero(c[:, 0] < np.median(c[:, 0]))], append=True, repair=False)


@pytest.mark.parametrize(("name", "make", "said"), [
    ("one triangle", lambda p: trimesh.Trimesh(p.vertices, p.faces[:1]),
     r"the reference scan covers \d\.\d % of the nominal pattern's camera-facing surface \(within 0\.5 mm\), less "
     r"than 90 %"),
    ("half", _half, r"the reference scan covers (4\d|5\d)\.\d % of the nominal pattern's camera-facing surface"),
    ("metres", lambda p: p.copy().apply_scale(0.001),
     r"the reference scan is 0\.1016 x 0\.1016 units but the nominal part is 101\.6 x 101\.6 mm \(0\.001 times its "
     r"size\): the scan is in metres"),
    ("inches", lambda p: p.copy().apply_scale(1 / 25.4), r"\(0\.03937 times its size\): the scan is in inches"),
    ("3 % large", lambda p: p.copy().apply_scale(1.03), r"\(1\.03 times its size\): more than 2 % larger"),
    ("3 % small", lambda p: p.copy().apply_scale(0.97), r"does not register .* \(its size is 0\.97 times the "
                                                         r"nominal part's\)"),
])
def test_a_scan_that_cannot_be_the_pattern_is_refused_saying_what_was_seen(cylinders, name, make, said):
    """A scan lies on the nominal one way (scan to nominal: 0 mm), but must cover it the other way and be its size."""
    scan = make(_part(cylinders))
    with pytest.raises(DepthfixError, match=said) as err:
        register_scan(scan, cylinders)
    assert "\n" not in err.value.message


def test_a_scan_without_its_back_face_is_still_the_reference(cylinders):
    """A structured-light scan of a part lying on the table has no back: the camera-facing side is what counts."""
    part = _part(cylinders)
    front = part.submesh([np.flatnonzero(part.face_normals[:, 2] > -0.5)], append=True, repair=False)
    s = register_scan(front, cylinders)
    assert s.coverage == 1.0 and s.nominal_rms_mm < 1e-6 and s.size_ratio == pytest.approx(1.0, abs=1e-6)
    assert s.to_json()["coverage"] == 1.0


@pytest.mark.parametrize("ext", ["stl", "ply"])
def test_non_finite_scan_vertices_are_refused_not_dropped(tmp_path, cylinders, ext):
    part = _part(cylinders)
    v = part.vertices.copy()
    v[7] = [np.nan, 0.0, 1.0]
    v[9, 2] = np.inf
    with np.errstate(invalid="ignore"):  # the writer's face normals of the NaN faces
        trimesh.Trimesh(v, part.faces, process=False).export(tmp_path / f"scan.{ext}")
    with pytest.raises(DepthfixError, match=r"scan\.(stl|ply) has \d+ vertices with non-finite coordinates"):
        read_scan(tmp_path / f"scan.{ext}")
