"""What the LocalFarm end-to-end tests do over the control protocol: run a campaign to its end,
query the memory."""

from __future__ import annotations

import time

from shared.protocol_control import ControlClient, QueryRequest, StatusRequest, SubmitRequest


def query(c: ControlClient, sql: str) -> list[dict]:
    rep = c.request(QueryRequest(sql=sql, limit=1000))
    assert rep.ok, rep.error
    return [dict(zip(rep.columns, row)) for row in rep.rows]


def run_campaign(c: ControlClient, text: str, timeout_s: float = 180.0):
    """Submit ``text`` and poll until the campaign is done or cancelled; its id and last status."""
    rep = c.request(SubmitRequest(text=text))
    assert rep.ok, rep.error
    t0 = time.monotonic()
    while True:
        st = c.request(StatusRequest(campaign_id=rep.campaign_id)).campaigns[0]
        if st.state in ("done", "cancelled"):
            return rep.campaign_id, st
        assert time.monotonic() - t0 < timeout_s, st
        time.sleep(0.3)
