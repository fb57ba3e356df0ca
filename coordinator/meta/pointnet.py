"""The PointNet encoder (no T-Nets) that produces the 1024-d global shape feature.

Layout (``../shared/models/README.md``; ModelNet40-trained checkpoint from vinits5/learning3d):
five shared 1-D convolutions 3→64→64→64→128→1024, each followed by batch norm and ReLU, then a
max-pool over the points. State-dict keys: ``conv1..conv5.{weight,bias}`` (weights
``[out, in, 1]``) and ``bn1..bn5.{weight,bias,running_mean,running_var,num_batches_tracked}``.
Always evaluated in ``eval()`` mode (batch-norm running statistics, no dropout).

torch is imported here only; :mod:`coordinator.meta.similarity` imports this module lazily so
the geometric fallback works without torch.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from torch import nn

from shared.errors import SimilarityError

#: (in, out) channels of conv1..conv5.
CHANNELS: tuple[tuple[int, int], ...] = ((3, 64), (64, 64), (64, 64), (64, 128), (128, 1024))
FEATURE_DIM = 1024


def expected_layout() -> dict[str, tuple[int, ...]]:
    """Every state-dict key the encoder needs, with its shape."""
    keys: dict[str, tuple[int, ...]] = {}
    for i, (cin, cout) in enumerate(CHANNELS, start=1):
        keys[f"conv{i}.weight"] = (cout, cin, 1)
        keys[f"conv{i}.bias"] = (cout,)
        for p in ("weight", "bias", "running_mean", "running_var"):
            keys[f"bn{i}.{p}"] = (cout,)
        keys[f"bn{i}.num_batches_tracked"] = ()
    return keys


class PointNetEncoder(nn.Module):
    """x: (B, 3, N) float32 points in the unit sphere → (B, 1024) max-pooled global feature."""

    def __init__(self) -> None:
        super().__init__()
        for i, (cin, cout) in enumerate(CHANNELS, start=1):
            setattr(self, f"conv{i}", nn.Conv1d(cin, cout, 1))
            setattr(self, f"bn{i}", nn.BatchNorm1d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i in range(1, len(CHANNELS) + 1):
            x = torch.relu(getattr(self, f"bn{i}")(getattr(self, f"conv{i}")(x)))
        return torch.max(x, dim=2).values


def _unwrap(obj: object) -> dict:
    """Accept a bare state dict, or one wrapped as {'state_dict'|'model': ...}, with an optional
    'module.' (DataParallel) prefix."""
    if isinstance(obj, dict) and not any(isinstance(v, torch.Tensor) for v in obj.values()):
        for key in ("state_dict", "model", "model_state_dict"):
            if isinstance(obj.get(key), dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict):
        raise SimilarityError(
            f"the checkpoint holds a {type(obj).__name__}, not a state dict; expected a PyTorch state_dict "
            "with keys conv1..conv5 and bn1..bn5 (see shared/models/README.md)"
        )
    if obj and all(str(k).startswith("module.") for k in obj):
        obj = {str(k)[len("module."):]: v for k, v in obj.items()}
    return obj


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_encoder(path: str | Path) -> tuple[PointNetEncoder, str]:
    """Load a checkpoint of the documented layout; returns (encoder in eval mode, file sha256).

    Raises :class:`SimilarityError` when the file is missing or unreadable, or its keys or
    shapes differ from :func:`expected_layout` (the message lists what was expected).
    """
    p = Path(path)
    if not p.is_file():
        raise SimilarityError(
            f"PointNet checkpoint {str(p)!r} does not exist; set BOFARM_POINTNET_CHECKPOINT or pass "
            "checkpoint=... (the development copy is ../shared/models/pointnet_modelnet40.t7)"
        )
    try:
        raw = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        raise SimilarityError(
            f"cannot read PointNet checkpoint {str(p)!r} ({type(e).__name__}: {e}); "
            "expected a PyTorch state_dict saved with torch.save"
        ) from e
    sd = _unwrap(raw)
    want = expected_layout()
    missing = sorted(set(want) - set(sd))
    unexpected = sorted(set(sd) - set(want))
    wrong = sorted(
        f"{k}: {tuple(sd[k].shape)} (expected {want[k]})"
        for k in set(want) & set(sd)
        if not isinstance(sd[k], torch.Tensor) or tuple(sd[k].shape) != want[k]
    )
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"missing keys {missing[:6]}{' ...' if len(missing) > 6 else ''}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected[:6]}{' ...' if len(unexpected) > 6 else ''}")
        if wrong:
            parts.append(f"wrong shapes {wrong[:4]}")
        raise SimilarityError(
            f"{p.name} is not a PointNet encoder checkpoint of the expected layout ({'; '.join(parts)}). "
            "Expected conv1..conv5.{weight,bias} with channels 3→64→64→64→128→1024 (weights [out, in, 1]) "
            "and bn1..bn5.{weight,bias,running_mean,running_var,num_batches_tracked}; no T-Nets"
        )
    enc = PointNetEncoder()
    enc.load_state_dict({k: sd[k] for k in want}, strict=True)
    enc.eval()
    return enc, file_sha256(p)


def encode(encoder: PointNetEncoder, clouds: np.ndarray) -> np.ndarray:
    """clouds: (B, N, 3) normalised points → (B, 1024) float64 features (no gradients)."""
    if clouds.ndim != 3 or clouds.shape[2] != 3:
        raise SimilarityError(f"expected (B, N, 3) point clouds, got shape {clouds.shape}")
    x = torch.from_numpy(np.ascontiguousarray(clouds.transpose(0, 2, 1), dtype=np.float32))
    with torch.inference_mode():
        out = encoder(x)
    return out.numpy().astype(np.float64)
