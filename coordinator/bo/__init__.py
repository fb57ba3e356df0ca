"""The Bayesian-optimisation engine: one run as a pure ask/tell state machine.

Public API (docs/architecture.md, "BO engine"; docs/api.md)::

    run = BORun(space, BOConfig(), seed=7, seed_points=None)
    props = run.ask(n=1); run.tell(p.iteration, score); run.tell_failure(p.iteration, reason)
    run.phase, run.pending, run.done, run.result; BORun.from_state(run.to_state())

Pieces, usable alone: :mod:`.gp` (surrogates), :mod:`.eqi` (the infill criterion, pure
functions), :mod:`.infill` (CMA-ES maximiser), :mod:`.design` (maximin LHS).
"""

from coordinator.bo.config import BOConfig, Phase, Proposal, RunResult
from coordinator.bo.run import BORun

__all__ = ["BORun", "BOConfig", "Phase", "Proposal", "RunResult"]
