"""User meshes: valid ones load (repaired where safe); bad ones raise MeshError saying what to do."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared.errors import MeshError
from shared.meshes import load_user_mesh, parse_mesh_bytes, to_obj_bytes
from shared.objects import ObjectRole


def _write(mesh: trimesh.Trimesh, path: Path) -> Path:
    mesh.export(path)
    return path


def test_valid_mesh_in_millimetres_with_scale(tmp_path: Path) -> None:
    p = _write(trimesh.creation.box(extents=(60.0, 40.0, 20.0)), tmp_path / "block.stl")
    spec, data = load_user_mesh(p, scale=0.001, density_kg_m3=1000.0)
    assert spec.name == "block" and spec.role is ObjectRole.USER
    assert spec.mesh_sha256 == hashlib.sha256(data).hexdigest()
    assert spec.mass_kg == pytest.approx(0.048, abs=1e-4)
    mesh = parse_mesh_bytes(data)
    np.testing.assert_allclose(np.sort(mesh.extents), [0.02, 0.04, 0.06], atol=1e-6)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-6)
    # deterministic
    assert load_user_mesh(p, scale=0.001)[1] == data


def test_small_hole_is_repaired(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    open_box = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)  # one triangle missing
    assert not open_box.is_watertight
    p = _write(open_box, tmp_path / "open.obj")
    spec, data = load_user_mesh(p, mass_kg=0.1)
    m = parse_mesh_bytes(data)
    m.merge_vertices()
    assert m.is_watertight and spec.mass_kg == 0.1


def test_open_mesh_is_refused_unless_allowed(tmp_path: Path) -> None:
    sheet = trimesh.Trimesh(
        vertices=[[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0.01], [0, 0.05, 0.02], [0.025, 0.025, 0.03]],
        faces=[[0, 1, 4], [1, 2, 4], [2, 3, 4]],
        process=False,
    )
    p = _write(sheet, tmp_path / "sheet.obj")
    with pytest.raises(MeshError, match="not watertight.*boundary edges.*allow_open"):
        load_user_mesh(p)
    with pytest.raises(MeshError, match="mass"):
        load_user_mesh(p, allow_open=True)
    spec, _ = load_user_mesh(p, allow_open=True, mass_kg=0.05)
    assert spec.mass_kg == 0.05


def test_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.obj"
    p.write_bytes(b"")
    with pytest.raises(MeshError, match="empty"):
        load_user_mesh(p)


def test_file_without_triangles(tmp_path: Path) -> None:
    p = tmp_path / "points.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="no triangles"):
        load_user_mesh(p)


def test_unreadable_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match="does not exist"):
        load_user_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "garbage.stl"
    bad.write_bytes(b"\x00\x01 this is not an stl file at all" * 3)
    with pytest.raises(MeshError):
        load_user_mesh(bad)
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    with pytest.raises(MeshError, match="unsupported mesh format"):
        load_user_mesh(txt)


def test_absurd_scale_says_what_it_found_and_suggests_a_scale(tmp_path: Path) -> None:
    p = _write(trimesh.creation.box(extents=(80.0, 50.0, 30.0)), tmp_path / "mm_box.stl")
    with pytest.raises(MeshError, match=r"absurd size.*80\.0.*scale=0\.001 if the file is in millimetres"):
        load_user_mesh(p)  # millimetres read as metres: 80 m
    tiny = _write(trimesh.creation.box(extents=(0.001, 0.001, 0.001)), tmp_path / "tiny.stl")
    with pytest.raises(MeshError, match="absurd size"):
        load_user_mesh(tiny)
    with pytest.raises(MeshError, match="scale must be a positive"):
        load_user_mesh(p, scale=-1.0)


def test_nan_vertices(tmp_path: Path) -> None:
    p = tmp_path / "nan.obj"
    p.write_text("v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv nan 0 0.05\nf 1 2 3\nf 1 2 4\nf 2 3 4\nf 1 3 4\n")
    with pytest.raises(MeshError, match="NaN"):
        load_user_mesh(p)


def test_bad_name_is_a_mesh_error(tmp_path: Path) -> None:
    p = _write(trimesh.creation.box(extents=(0.05, 0.04, 0.03)), tmp_path / "ok.obj")
    with pytest.raises(MeshError, match="is not an object name: use 1-64 letters"):
        load_user_mesh(p, name="has spaces!")


def test_obj_writer_is_deterministic_and_normalises_negative_zero() -> None:
    v = np.array([[-0.0, 0.0, 1e-9], [1.0, 0, 0], [0, 1.0, 0]])
    data = to_obj_bytes(v, np.array([[0, 1, 2]]), header="x")
    assert data == b"# x\nv 0.000000 0.000000 0.000000\nv 1.000000 0.000000 0.000000\nv 0.000000 1.000000 0.000000\nf 1 2 3\n"
    with pytest.raises(MeshError):
        to_obj_bytes(np.zeros((3, 2)), np.array([[0, 1, 2]]))


def test_non_manifold_mesh_is_refused(tmp_path: Path) -> None:
    # Two closed tetrahedra glued along one edge: that edge has four faces.
    a = np.array([[0, 0, 0], [0.03, 0, 0], [0.015, 0.03, 0], [0.015, 0.01, 0.03]], float)
    b = a.copy()
    b[2] = [0.015, -0.03, 0]
    b[3] = [0.015, -0.01, -0.03]
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    mesh = trimesh.Trimesh(np.vstack([a, b]), np.vstack([tet, tet + 4]), process=False)
    p = _write(mesh, tmp_path / "bowtie.obj")
    with pytest.raises(MeshError, match=r"not watertight.*[1-9]\d* non-manifold edges"):
        load_user_mesh(p)
