"""Which runs may ask for proposals now: campaigns by priority then age, round-robin across runs.

Pure (no clock, no I/O): the service passes the runs that want an ask and the free capacity
(idle worker slots minus jobs already queued or being proposed), and gets back the runs to
permit, in order. A permitted run asks a whole batch (its :meth:`RunMachine.next_ask_size`), so
one idle slot can start a batch of several points: that is how the scheduler batches proposals
when slots are idle. The batch sizes themselves never depend on timing (determinism).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Candidate:
    """A run that wants to ask. ``campaign_order``: the campaign's submission order (age)."""

    run_id: str
    campaign_id: str
    run_index: int
    priority: int
    campaign_order: int
    ask_size: int


@dataclass
class Scheduler:
    """Round-robin cursor per campaign: the last run index served."""

    _cursor: dict[str, int] = field(default_factory=dict)

    def pick(self, candidates: Sequence[Candidate], capacity: int) -> list[str]:
        """Runs to permit, best first, while ``capacity > 0``; each consumes its ``ask_size``.

        Campaigns are served by priority (higher first), then age (older first); within a
        campaign, runs take turns starting after the one served last.
        """
        if capacity <= 0 or not candidates:
            return []
        by_campaign: dict[str, list[Candidate]] = {}
        for c in candidates:
            by_campaign.setdefault(c.campaign_id, []).append(c)
        order = sorted(by_campaign, key=lambda cid: (-by_campaign[cid][0].priority, by_campaign[cid][0].campaign_order, cid))
        picked: list[str] = []
        for cid in order:
            runs = sorted(by_campaign[cid], key=lambda c: c.run_index)
            last = self._cursor.get(cid, -1)
            start = next((i for i, c in enumerate(runs) if c.run_index > last), 0)
            for c in runs[start:] + runs[:start]:
                if capacity <= 0:
                    return picked
                picked.append(c.run_id)
                capacity -= max(1, c.ask_size)
                self._cursor[cid] = c.run_index
        return picked

    def forget(self, campaign_id: str) -> None:
        """Drop a finished or cancelled campaign's cursor."""
        self._cursor.pop(campaign_id, None)
