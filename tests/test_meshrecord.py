"""The reference mesh read with NumPy (depthfix.meshrecord) against trimesh, the reader it replaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from depthfix.bundle import load_bundle
from depthfix.camera import Intrinsics
from depthfix.errors import DepthfixError
from depthfix.meshrecord import MeshRecord, load_reference_record, read_reference_ply
from depthfix.pose import Pose
from depthfix.published import parse_ply_header
from depthfix.raycast import render_depth


@pytest.mark.parametrize("name", ["vertical-cylinders", "angled-plates"])
def test_the_numpy_reader_gives_trimeshs_arrays_and_derived_quantities_bit_for_bit(bundle_dir, name):
    path = bundle_dir(name) / "reference.ply"
    record = load_reference_record(path)
    oracle = trimesh.load_mesh(path, file_type="ply", process=False)
    labels = np.asarray(oracle.metadata["_ply_raw"]["face"]["data"]["feature"]).reshape(-1)
    assert record.vertices.dtype == np.float64 and record.faces.dtype == np.int64
    assert np.array_equal(record.vertices, oracle.vertices)
    assert np.array_equal(record.faces, oracle.faces)
    assert np.array_equal(record.face_labels, labels)
    # the same float64 operations in the same order: equal, not close
    assert np.array_equal(record.face_normals, oracle.face_normals)
    assert np.array_equal(record.area_faces, oracle.area_faces)
    assert np.array_equal(record.bounds, oracle.bounds)
    assert record.scale == oracle.scale


def test_bundle_reference_is_a_trimesh_of_the_same_arrays(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    assert isinstance(b.reference, trimesh.Trimesh)
    assert np.array_equal(b.reference.vertices, b.mesh.vertices) and np.array_equal(b.reference.faces, b.mesh.faces)
    assert np.array_equal(b.reference.face_attributes["feature"], b.face_labels)


def test_rays_cast_at_the_record_hit_what_they_hit_on_the_trimesh(vertical_cylinders_bundle):
    b = load_bundle(vertical_cylinders_bundle)
    k = Intrinsics(width=64, height=48, fx=300.0, fy=300.0, ppx=31.5, ppy=23.5)  # 130 x 100 mm at 610 mm
    tilt = np.radians(4.0)
    R = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(tilt), -np.sin(tilt)], [0.0, np.sin(tilt), np.cos(tilt)]])
    pose = Pose(np.diag([1.0, -1.0, -1.0]) @ R, np.array([3.0, -2.0, 610.0]))  # camera looking down -z
    z_record, face_record = render_depth(b.mesh, k, pose)
    z_oracle, face_oracle = render_depth(b.reference, k, pose)
    assert (face_record >= 0).mean() > 0.6  # the fixture fills the view but for its through-window
    assert np.array_equal(face_record, face_oracle)
    assert np.array_equal(z_record, z_oracle, equal_nan=True)


_TRIANGLE = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
             "element face 1\nproperty list uchar int vertex_indices\nproperty int feature\nend_header\n"
             "0 0 0\n2 0 0\n0 2 0\n3 0 1 2 5\n")


def _header(data: bytes):
    return parse_ply_header(Path("reference.ply"), data)


def test_an_ascii_reference_is_read_by_trimesh_with_the_same_checks(tmp_path):
    path = tmp_path / "reference.ply"
    path.write_text(_TRIANGLE, encoding="ascii")
    data = path.read_bytes()
    assert read_reference_ply(data, *_header(data)) is None  # not the generator's layout: trimesh reads it
    record = load_reference_record(path)
    assert record.vertices.tolist() == [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]
    assert record.faces.tolist() == [[0, 1, 2]] and record.face_labels.tolist() == [5]
    assert record.area_faces.tolist() == [2.0]


def _binary(faces: list[tuple[int, ...]], extra: bytes = b"") -> bytes:
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [2, 2, 0]], dtype="<f4")
    head = ("ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\n"
            "property int feature\nend_header\n").encode("ascii")
    body = b"".join(bytes([len(f)]) + np.array(f, dtype="<i4").tobytes() + np.array([7], dtype="<i4").tobytes()
                    for f in faces)
    return head + vertices.tobytes() + body + extra


def test_the_generators_binary_layout_is_read_and_anything_else_is_left_to_trimesh():
    good = _binary([(0, 1, 2), (1, 3, 2)])
    record = read_reference_ply(good, *_header(good))
    assert isinstance(record, MeshRecord)
    assert record.faces.tolist() == [[0, 1, 2], [1, 3, 2]] and record.face_labels.tolist() == [7, 7]
    assert record.face_normals.tolist() == [[0.0, -0.0, 1.0], [0.0, -0.0, 1.0]]  # counter-clockwise seen from +z
    quad = _binary([(0, 1, 3, 2)])
    assert read_reference_ply(quad, *_header(quad)) is None
    longer = _binary([(0, 1, 2)], extra=b"\0")
    assert read_reference_ply(longer, *_header(longer)) is None
    shorter = _binary([(0, 1, 2)])[:-1]
    assert read_reference_ply(shorter, *_header(shorter)) is None


def test_a_face_on_a_missing_vertex_is_refused(tmp_path):
    path = tmp_path / "reference.ply"
    path.write_bytes(_binary([(0, 1, 9)]))
    with pytest.raises(DepthfixError, match="faces on missing vertices"):
        load_reference_record(path)
