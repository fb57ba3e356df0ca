"""The search space: named continuous parameters with bounds, shared by both sides.

A point is a ``dict[str, float]`` keyed by parameter name. Internally the optimiser works in the
unit cube ``[0, 1]^d``; :meth:`SearchSpace.to_unit` and :meth:`SearchSpace.from_unit` convert
``(n, d)`` arrays both ways, in the order of :attr:`SearchSpace.names`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from shared.errors import SearchSpaceError


class Parameter(BaseModel):
    """One continuous parameter ``lo <= x <= hi``."""

    model_config = ConfigDict(frozen=True)

    name: str
    lo: float
    hi: float

    @model_validator(mode="after")
    def _check(self) -> Parameter:
        if not (math.isfinite(self.lo) and math.isfinite(self.hi)):
            raise ValueError(f"parameter {self.name!r}: bounds must be finite, got [{self.lo}, {self.hi}]")
        if self.lo >= self.hi:
            raise ValueError(
                f"parameter {self.name!r}: lower bound {self.lo} must be below upper bound {self.hi}"
            )
        return self

    @property
    def width(self) -> float:
        return self.hi - self.lo


class SearchSpace(BaseModel):
    """An ordered box of named parameters."""

    model_config = ConfigDict(frozen=True)

    parameters: tuple[Parameter, ...]

    @model_validator(mode="after")
    def _unique(self) -> SearchSpace:
        names = [p.name for p in self.parameters]
        if not names:
            raise ValueError("a search space needs at least one parameter")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate parameter names: {dup}")
        return self

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_bounds(cls, bounds: Mapping[str, Sequence[float]]) -> SearchSpace:
        """Build from ``{"p1": (lo, hi), ...}``, keeping the mapping's order.

        Raises :class:`SearchSpaceError` with the offending parameter for bad bounds.
        """
        try:
            params = tuple(Parameter(name=n, lo=float(b[0]), hi=float(b[1])) for n, b in bounds.items())
            return cls(parameters=params)
        except (ValueError, TypeError, IndexError) as e:
            raise SearchSpaceError(f"invalid bounds: {e}") from e

    # -- views ----------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def dim(self) -> int:
        return len(self.parameters)

    @property
    def lower(self) -> np.ndarray:
        return np.array([p.lo for p in self.parameters], dtype=float)

    @property
    def upper(self) -> np.ndarray:
        return np.array([p.hi for p in self.parameters], dtype=float)

    def bounds(self) -> dict[str, tuple[float, float]]:
        return {p.name: (p.lo, p.hi) for p in self.parameters}

    def __getitem__(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise SearchSpaceError(f"unknown parameter {name!r}; known: {', '.join(self.names)}")

    # -- checks ---------------------------------------------------------------------------
    def validate_point(self, point: Mapping[str, float], *, tol: float = 0.0) -> dict[str, float]:
        """Return ``point`` as an ordered dict after checking names, finiteness and bounds.

        Nothing is clipped: a value outside ``[lo - tol, hi + tol]`` raises
        :class:`SearchSpaceError` naming the parameter and its bounds.
        """
        missing = [n for n in self.names if n not in point]
        unknown = [n for n in point if n not in self.names]
        if missing or unknown:
            parts = []
            if missing:
                parts.append(f"missing {missing}")
            if unknown:
                parts.append(f"unknown {unknown}")
            raise SearchSpaceError(
                f"parameter names do not match the search space ({'; '.join(parts)}); "
                f"expected exactly {list(self.names)}"
            )
        out: dict[str, float] = {}
        for p in self.parameters:
            v = float(point[p.name])
            if not math.isfinite(v):
                raise SearchSpaceError(f"parameter {p.name!r} is {v}; it must be a finite number")
            if v < p.lo - tol or v > p.hi + tol:
                raise SearchSpaceError(
                    f"parameter {p.name!r} = {v} is outside its bounds [{p.lo}, {p.hi}]"
                )
            out[p.name] = v
        return out

    def contains_space(self, other: SearchSpace) -> bool:
        """True when ``other`` has the same names and is a sub-box of this space."""
        if other.names != self.names:
            return False
        return bool(np.all(other.lower >= self.lower) and np.all(other.upper <= self.upper))

    # -- scaling --------------------------------------------------------------------------
    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """``x: (n, d)`` (or ``(d,)``) in raw units -> same shape in the unit cube."""
        x = np.asarray(x, dtype=float)
        return (x - self.lower) / (self.upper - self.lower)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """``u: (n, d)`` (or ``(d,)``) in the unit cube -> raw units, ``lo + u (hi - lo)``."""
        u = np.asarray(u, dtype=float)
        return self.lower + u * (self.upper - self.lower)

    def point_to_array(self, point: Mapping[str, float]) -> np.ndarray:
        """A validated point dict -> ``(d,)`` raw array in :attr:`names` order."""
        p = self.validate_point(point)
        return np.array([p[n] for n in self.names], dtype=float)

    def array_to_point(self, x: np.ndarray) -> dict[str, float]:
        """``(d,)`` raw array -> point dict (validated, so out-of-bounds raises)."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape[0] != self.dim:
            raise SearchSpaceError(f"expected {self.dim} values, got {x.shape[0]}")
        return self.validate_point({n: float(v) for n, v in zip(self.names, x)})

    def with_bounds(self, bounds: Mapping[str, Sequence[float]]) -> SearchSpace:
        """A copy with some bounds replaced (e.g. reduced bounds); names and order kept."""
        unknown = [n for n in bounds if n not in self.names]
        if unknown:
            raise SearchSpaceError(f"unknown parameters {unknown}; known: {list(self.names)}")
        merged = {p.name: bounds.get(p.name, (p.lo, p.hi)) for p in self.parameters}
        return SearchSpace.from_bounds(merged)


#: The grasping software's 9 parameters and their default bounds (paper, Table II).
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "p1": (-20.0, 20.0),
    "p2": (5.0, 15.0),
    "p3": (16.0, 100.0),
    "p4": (5.0, 30.0),
    "p5": (5.0, 30.0),
    "p6": (5.0, 40.0),
    "p7": (30.0, 300.0),
    "p8": (5.0, 20.0),
    "p9": (1.0, 10.0),
}

DEFAULT_SPACE: SearchSpace = SearchSpace.from_bounds(DEFAULT_BOUNDS)
