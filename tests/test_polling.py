"""tests/polling.py: the tests' one way to wait for a condition."""

from __future__ import annotations

import pytest

from tests.polling import wait_for


def test_wait_for_returns_the_first_truthy_value_and_retries_only_listed_errors() -> None:
    seen = iter([None, ConnectionError("not yet"), 0, "ready"])

    def fn():
        v = next(seen)
        if isinstance(v, Exception):
            raise v
        return v

    assert wait_for(fn, 5.0, "ready", poll_s=0.001, retry_on=(ConnectionError,)) == "ready"
    with pytest.raises(KeyError):
        wait_for(lambda: {}["x"], 5.0, "a key", poll_s=0.001, retry_on=(ConnectionError,))


def test_wait_for_fails_with_what_and_the_last_value_seen() -> None:
    with pytest.raises(AssertionError, match=r"not within 0.05 s: the answer \(last seen: 0\)"):
        wait_for(lambda: 0, 0.05, "the answer", poll_s=0.01)
