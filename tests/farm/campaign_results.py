"""What two runs of one campaign must agree on, in a form that compares across campaign ids."""

from __future__ import annotations


def summary(store, cid):
    """Results and evaluations of campaign ``cid`` in ``store``, keyed by run suffix (campaign ids
    differ between two campaigns of the same file)."""
    res = sorted((r.run_id.rsplit("/", 1)[1], r.final_mean, tuple(r.final_scores), tuple(sorted(r.best_params.items())))
                 for r in store.run_results() if r.campaign_id == cid)
    ev = sorted((e.run_id.rsplit("/", 1)[1], e.iteration, e.attempt_id, e.seed, e.score, tuple(sorted(e.params.items())))
                for e in store.evaluations() if e.campaign_id == cid)
    return res, ev
