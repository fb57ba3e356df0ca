"""The built-in catalogue: determinism, validity of every mesh, pairs, foreign objects."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared import catalogue as cat
from shared.errors import UnknownObjectError
from shared.meshes import MAX_EXTENT_M, parse_mesh_bytes
from shared.objects import ObjectRole, ObjectSpec

ROOT = Path(__file__).resolve().parents[2]
BUILTIN = cat.names()


def test_catalogue_has_seven_pairs_and_dissimilar_objects() -> None:
    c = cat.catalogue()
    roles = [s.role for s in c.values()]
    assert roles.count(ObjectRole.TARGET) >= 7
    assert roles.count(ObjectRole.KNOWN) >= 7
    assert roles.count(ObjectRole.DISSIMILAR) >= 3
    pairs = cat.pairs()
    assert len(pairs) >= 7
    for target, known in pairs:
        assert c[target].role is ObjectRole.TARGET and c[known].role is ObjectRole.KNOWN
        assert c[target].sibling == known and c[known].sibling == target
        assert c[target].family == c[known].family is not None
    families = {c[t].family for t, _ in pairs}
    assert {"elbow", "pipe", "bracket", "hammer", "bottle", "box", "ring"} <= families


def test_dissimilar_pairs_cross_families() -> None:
    c = cat.catalogue()
    dp = cat.dissimilar_pairs()
    assert len(dp) >= 7
    for a, b in dp:
        assert a in c and b in c
        assert c[a].family != c[b].family
        assert c[a].sibling != b


def test_hashes_are_stable_within_a_process() -> None:
    first = {n: hashlib.sha256(cat.mesh_bytes(n)).hexdigest() for n in BUILTIN}
    cat._build.cache_clear()  # regenerate from the recipes
    second = {n: hashlib.sha256(cat.mesh_bytes(n)).hexdigest() for n in BUILTIN}
    assert first == second
    assert len(set(first.values())) == len(first)  # every object is a distinct mesh
    for n, spec in cat.catalogue().items():
        assert spec.mesh_sha256 == first[n]


def test_hashes_are_stable_across_processes() -> None:
    code = (
        "import json\nfrom shared import catalogue as c\n"
        "print(json.dumps({n: s.mesh_sha256 for n, s in c.catalogue().items()}))\n"
    )
    outs = [
        subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True)
        for _ in range(2)
    ]
    a, b = (json.loads(o.stdout.strip().splitlines()[-1]) for o in outs)
    assert a == b
    assert a == {n: s.mesh_sha256 for n, s in cat.catalogue().items()}


@pytest.mark.parametrize("name", BUILTIN)
def test_every_builtin_mesh_is_valid(name: str) -> None:
    spec = cat.get(name)
    assert isinstance(spec, ObjectSpec)
    data = cat.mesh_bytes(name)
    assert data.startswith(b"# bofarm catalogue v")
    mesh = parse_mesh_bytes(data)
    # Watertight and consistently wound, positive volume (re-checked after merging duplicates).
    m = mesh.copy()
    m.merge_vertices()
    assert m.is_watertight and m.is_winding_consistent, name
    assert m.volume > 0, name
    st = cat.stats(name)
    assert st.watertight and st.volume_m3 == pytest.approx(float(mesh.volume))
    # Graspable sizes: the smallest side fits the 100 mm opening, nothing outside 5 mm–0.5 m.
    assert min(st.extents_m) <= 0.100
    assert 0.005 <= max(st.extents_m) <= MAX_EXTENT_M
    assert 8 <= st.n_faces <= 3000
    assert 0 < spec.mass_kg <= 2.0 and 0 < spec.friction <= 1.0


@pytest.mark.parametrize("name", [n for n in BUILTIN if n not in {"hammer_large", "hammer_small"}])
def test_origin_is_the_centre_of_mass(name: str) -> None:
    mesh = cat.load_mesh(name)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=2e-6)


def test_hammer_origin_is_the_density_weighted_centre_of_mass() -> None:
    mesh = cat.load_mesh("hammer_large")
    bodies = mesh.split(only_watertight=False)
    assert len(bodies) == 2
    head, handle = sorted(bodies, key=lambda b: b.extents[1], reverse=True)
    com = (7850 * head.volume * head.center_mass + 700 * handle.volume * handle.center_mass) / (
        7850 * head.volume + 700 * handle.volume
    )
    np.testing.assert_allclose(com, 0.0, atol=2e-6)
    assert cat.get("hammer_large").mass_kg == pytest.approx(7850 * head.volume + 700 * handle.volume, abs=1e-3)


def test_siblings_are_similar_in_size_but_differ() -> None:
    for t, k in cat.pairs():
        et, ek = np.array(cat.stats(t).extents_m), np.array(cat.stats(k).extents_m)
        ratio = np.sort(et) / np.sort(ek)
        assert np.all(ratio > 1.0) and np.all(ratio < 1.6), (t, k, ratio)


def test_elbow_diameters_match_the_prototype_openings() -> None:
    # The prototype needed a 40 mm opening for the larger elbow and 32 mm for the smaller one.
    assert cat.stats("elbow_large").extents_mm[2] == pytest.approx(32.0)
    assert cat.stats("elbow_small").extents_mm[2] == pytest.approx(25.0)


def test_write_mesh_is_content_addressed(tmp_path: Path) -> None:
    p = cat.write_mesh("ring_large", tmp_path)
    assert p.name == f"{cat.get('ring_large').mesh_sha256}.obj"
    assert hashlib.sha256(p.read_bytes()).hexdigest() == cat.get("ring_large").mesh_sha256
    mtime = p.stat().st_mtime_ns
    assert cat.write_mesh("ring_large", tmp_path) == p and p.stat().st_mtime_ns == mtime
    p.write_bytes(b"corrupted")
    assert cat.write_mesh("ring_large", tmp_path).read_bytes() == cat.mesh_bytes("ring_large")
    loaded = trimesh.load(p, force="mesh")
    assert loaded.is_watertight


def test_unknown_object() -> None:
    with pytest.raises(UnknownObjectError, match="unknown object 'nope'.*elbow_large"):
        cat.get("nope")
    with pytest.raises(UnknownObjectError):
        cat.mesh_bytes("nope")


def test_foreign_objects_from_pybullet_data() -> None:
    if cat.pybullet_data_dir() is None:
        assert "not installed" in (cat.foreign_unavailable_reason() or "")
        with pytest.raises(UnknownObjectError, match="pybullet_data is not installed"):
            cat.get("duck")
        return
    assert cat.foreign_unavailable_reason() is None
    f = cat.foreign_objects()
    assert {"duck", "teddy", "mug"} <= set(f)
    for name, spec in f.items():
        assert spec.role is ObjectRole.FOREIGN
        data = cat.mesh_bytes(name)
        assert hashlib.sha256(data).hexdigest() == spec.mesh_sha256
        st = cat.stats(name)
        assert 0.03 < max(st.extents_m) < 0.2, (name, st.extents_m)  # scaled to metres by the URDF
    assert cat.get("duck").friction == 1.0 and cat.get("mug").mass_kg == 1.0
    assert "duck" in cat.catalogue(include_foreign=True) and "duck" not in cat.catalogue()


def test_shared_catalogue_does_not_load_pybullet() -> None:
    code = (
        "import sys\nfrom shared import catalogue as c\nc.catalogue(include_foreign=True)\n"
        "print('pybullet' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
