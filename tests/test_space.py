import numpy as np
import pytest

from shared.errors import BofarmError, SearchSpaceError
from shared.space import DEFAULT_BOUNDS, DEFAULT_SPACE, SearchSpace


def test_default_space_has_the_paper_bounds() -> None:
    assert DEFAULT_SPACE.names == tuple(f"p{i}" for i in range(1, 10))
    assert DEFAULT_SPACE.bounds()["p3"] == (16.0, 100.0)
    assert DEFAULT_SPACE.bounds()["p7"] == (30.0, 300.0)
    assert DEFAULT_SPACE.bounds() == DEFAULT_BOUNDS


def test_unit_scaling_round_trip() -> None:
    rng = np.random.default_rng(0)
    u = rng.random((7, 9))
    x = DEFAULT_SPACE.from_unit(u)
    assert np.all(x >= DEFAULT_SPACE.lower) and np.all(x <= DEFAULT_SPACE.upper)
    np.testing.assert_allclose(DEFAULT_SPACE.to_unit(x), u, rtol=0, atol=1e-12)
    assert DEFAULT_SPACE.from_unit(np.zeros(9))[2] == 16.0


@pytest.mark.parametrize("bounds", [{"a": (1, 1)}, {"a": (2, 1)}, {"a": (0, float("inf"))}])
def test_bad_bounds_raise(bounds) -> None:
    with pytest.raises(SearchSpaceError, match="a"):
        SearchSpace.from_bounds(bounds)


def test_validate_point_refuses_and_never_clips() -> None:
    good = {n: (lo + hi) / 2 for n, (lo, hi) in DEFAULT_BOUNDS.items()}
    assert DEFAULT_SPACE.validate_point(good) == good
    with pytest.raises(SearchSpaceError, match="missing"):
        DEFAULT_SPACE.validate_point({k: v for k, v in good.items() if k != "p4"})
    with pytest.raises(SearchSpaceError, match="unknown"):
        DEFAULT_SPACE.validate_point({**good, "p10": 1.0})
    with pytest.raises(SearchSpaceError, match=r"p3.*outside.*\[16.0, 100.0\]"):
        DEFAULT_SPACE.validate_point({**good, "p3": 100.5})
    with pytest.raises(SearchSpaceError, match="finite"):
        DEFAULT_SPACE.validate_point({**good, "p1": float("nan")})
    assert issubclass(SearchSpaceError, BofarmError)


def test_reduced_space_is_a_sub_box() -> None:
    reduced = DEFAULT_SPACE.with_bounds({"p3": (46, 92), "p7": (100, 220)})
    assert DEFAULT_SPACE.contains_space(reduced)
    assert not reduced.contains_space(DEFAULT_SPACE)
    with pytest.raises(SearchSpaceError):
        DEFAULT_SPACE.with_bounds({"q": (0, 1)})
