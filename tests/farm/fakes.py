"""Small fakes of the pieces the service builds on, for extra-fast logic tests only.

The real pieces (coordinator.bo.BORun, memory.MemoryStore, coordinator.dispatch.Dispatcher) are
tested against the service in test_service*.py once merged.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np


class FakePhase(Enum):
    INITIAL = "initial"
    INFILL = "infill"
    FINAL = "final"
    DONE = "done"
    ABORTED = "aborted"


@dataclass(frozen=True)
class FakeProposal:
    iteration: int
    phase: FakePhase
    params: dict[str, float]


@dataclass(frozen=True)
class FakeResult:
    best_params: dict[str, float]
    final_scores: list[float]
    final_mean: float


class FakeBO:
    """Ask/tell engine with the BORun interface: random points, the final phase repeats the best."""

    def __init__(self, n_init: int = 3, n_infill: int = 2, n_final: int = 2, seed: int = 0, dim: int = 9) -> None:
        self.dim = dim
        self.n_init, self.n_infill, self.n_final = n_init, n_infill, n_final
        self.rng = np.random.default_rng(seed)
        self.asked: dict[int, FakeProposal] = {}
        self.scores: dict[int, float | None] = {}
        self.asks: list[int] = []

    @property
    def total(self) -> int:
        return self.n_init + self.n_infill + self.n_final

    def _phase_of(self, it: int) -> FakePhase:
        if it < self.n_init:
            return FakePhase.INITIAL
        if it < self.n_init + self.n_infill:
            return FakePhase.INFILL
        return FakePhase.FINAL

    @property
    def phase(self) -> FakePhase:
        if len(self.scores) >= self.total:
            return FakePhase.DONE
        return self._phase_of(len(self.asked)) if len(self.asked) < self.total else FakePhase.FINAL

    @property
    def pending(self) -> dict[int, FakeProposal]:
        return {i: p for i, p in self.asked.items() if i not in self.scores}

    def ask(self, n: int = 1) -> list[FakeProposal]:
        self.asks.append(n)
        out = []
        for _ in range(n):
            it = len(self.asked)
            if it >= self.total:
                break
            ph = self._phase_of(it)
            if ph is FakePhase.INFILL and self.pending and not out:
                break
            if ph is FakePhase.FINAL:
                done = {i: s for i, s in self.scores.items() if s is not None and i < self.n_init + self.n_infill}
                best = max(done, key=lambda i: done[i]) if done else 0
                params = dict(self.asked[best].params)
            else:
                params = {f"p{j}": float(self.rng.uniform()) for j in range(1, self.dim + 1)}
            p = FakeProposal(it, ph, params)
            self.asked[it] = p
            out.append(p)
            if ph is not self._phase_of(it + 1):
                break
        return out

    def tell(self, iteration: int, score: float) -> None:
        if iteration not in self.pending:
            raise ValueError(f"iteration {iteration} not pending")
        self.scores[iteration] = score

    def tell_failure(self, iteration: int, reason: str) -> None:
        self.scores[iteration] = None

    @property
    def result(self) -> FakeResult | None:
        if self.phase is not FakePhase.DONE:
            return None
        fin = [s for i, s in self.scores.items() if i >= self.n_init + self.n_infill and s is not None]
        return FakeResult(dict(self.asked[self.total - 1].params), fin, float(np.mean(fin)) if fin else 0.0)

    def to_state(self) -> dict[str, Any]:
        return {
            "budget": [self.n_init, self.n_infill, self.n_final],
            "asked": {str(i): [p.phase.name, p.params] for i, p in self.asked.items()},
            "scores": {str(i): s for i, s in self.scores.items()},
            "rng": self.rng.bit_generator.state,
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> FakeBO:
        bo = cls(*state["budget"])
        bo.asked = {int(i): FakeProposal(int(i), FakePhase[ph], dict(pa)) for i, (ph, pa) in state["asked"].items()}
        bo.scores = {int(i): s for i, s in state["scores"].items()}
        bo.rng.bit_generator.state = state["rng"]
        return bo


# --- dispatcher ------------------------------------------------------------------------------
import hashlib  # noqa: E402
import queue  # noqa: E402
from collections import deque  # noqa: E402


def trivial_score(params: dict[str, float], seed: int) -> float:
    """Deterministic score in [0, 100] from (params, seed)."""
    blob = repr((sorted((k, round(v, 12)) for k, v in params.items()), seed)).encode()
    return int.from_bytes(hashlib.sha256(blob).digest()[:4], "big") % 10001 / 100.0


from coordinator.dispatch import JobDone, JobFailed, JobSpec  # noqa: E402,F401 - the real types


@dataclass
class FakeWorker:
    worker_id: str
    slots: int
    busy: int = 0
    done: int = 0
    failures: int = 0
    last_seen: float = 0.0


class FakeDispatcher:
    """In-process stand-in for coordinator.dispatch.Dispatcher: ``work()`` evaluates every
    in-flight job with :func:`trivial_score` and emits JobDone events."""

    def __init__(self, slots: int = 2) -> None:
        self.events: queue.Queue[Any] = queue.Queue()
        self.slots = slots
        self.waiting: deque[Any] = deque()
        self.inflight: list[Any] = []
        self.submitted: list[Any] = []
        self.cancelled: list[str] = []
        self.worker = FakeWorker("fake-w1", slots)
        self.fail_next: set[str] = set()  # job ids poisoned on their next run
        self.bad_outcome: set[str] = set()  # job ids whose evaluation FAILS (a FAILED outcome)
        self.reverse = False  # complete in-flight jobs in reverse order of dispatch

    def submit(self, job: Any) -> None:
        self.submitted.append(job)
        self.waiting.append(job)

    def cancel(self, job_ids: Any) -> None:
        ids = set(job_ids)
        self.cancelled.extend(ids)
        self.waiting = deque(j for j in self.waiting if j.job_id not in ids)
        self.inflight = [j for j in self.inflight if j.job_id not in ids]

    def _fill(self) -> None:
        while self.waiting and len(self.inflight) < self.slots:
            self.inflight.append(self.waiting.popleft())

    def free_slots(self) -> int:
        self._fill()
        return self.slots - len(self.inflight)

    def queued(self) -> int:
        return len(self.waiting)

    def workers(self) -> list[FakeWorker]:
        return [self.worker]

    def work(self) -> int:
        from shared.evaluation import EvalOutcome, EvalStatus

        self._fill()
        n = 0
        if self.reverse:
            self.inflight.reverse()
        for job in self.inflight:
            if job.job_id in self.bad_outcome:
                out = EvalOutcome(status=EvalStatus.FAILED, failure_reason="physics blew up", evaluator="fake")
                self.events.put(JobDone(job.job_id, 1, self.worker.worker_id, out))
            elif job.job_id in self.fail_next:
                self.fail_next.discard(job.job_id)
                self.events.put(JobFailed(job.job_id, 3, self.worker.worker_id, "worker lost", True))
            else:
                out = EvalOutcome(status=EvalStatus.OK, score=trivial_score(job.request.params, job.request.seed), evaluator="fake")
                self.events.put(JobDone(job.job_id, 1, self.worker.worker_id, out))
            self.worker.done += 1
            n += 1
        self.inflight = []
        return n
