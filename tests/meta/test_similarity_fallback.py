"""The geometric fallback: chosen automatically without a checkpoint, labelled, and useful."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coordinator.meta import similarity
from coordinator.meta.similarity import CHECKPOINT_ENV, FALLBACK_DESCRIPTOR, SimilarityModel, nearest
from shared import catalogue as cat
from shared.errors import SimilarityError

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def no_checkpoint(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    monkeypatch.setattr(similarity, "default_checkpoint_path", lambda: tmp_path / "absent.t7")


def test_auto_falls_back_with_a_warning_and_a_label(no_checkpoint: None, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="coordinator.meta.similarity"):
        m = SimilarityModel(n_samplings=2)
    assert m.descriptor == FALLBACK_DESCRIPTOR == "geometric-fallback+scale"
    assert m.is_fallback and m.model_version.startswith("geometric-fallback+scale/")
    assert m.describe()["fallback"] is True and m.describe()["checkpoint"] is None
    assert any("no PointNet checkpoint found" in r.getMessage() for r in caplog.records)
    f = m.feature(cat.mesh_bytes("cone"))
    assert f.shape == (m.dim,) == (56,) and np.all(np.isfinite(f))


def test_asking_for_pointnet_without_a_checkpoint_is_an_error(no_checkpoint: None) -> None:
    with pytest.raises(SimilarityError, match="needs a PointNet checkpoint.*geometric-fallback"):
        SimilarityModel("pointnet")


def test_fallback_finds_the_siblings(no_checkpoint: None) -> None:
    m = SimilarityModel(n_samplings=2)
    feats = {n: m.feature(cat.mesh_bytes(n)) for n in cat.names()}
    hits = sum(nearest(feats[t], {n: f for n, f in feats.items() if n != t}, 1)[0][0] == k for t, k in cat.pairs())
    assert hits >= 6  # the benchmark (8 samplings) finds 7/7; allow one miss at 2 samplings


def test_fallback_does_not_import_torch() -> None:
    code = (
        "import sys\nfrom coordinator.meta.similarity import SimilarityModel\nfrom shared import catalogue as c\n"
        "m = SimilarityModel('geometric-fallback+scale', n_samplings=1)\nm.feature(c.mesh_bytes('ball'))\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip().splitlines()[-1] == "False"
