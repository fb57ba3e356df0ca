"""Transfer BO: learn from the runs of similar problems, judged on the target's own data.

:class:`TransferRun` is a :class:`coordinator.bo.BORun` (same ask/tell protocol, phases,
failure policies and :class:`~coordinator.bo.RunResult`) whose surrogate is a **ranking-weighted
ensemble** of one GP per source plus the target's own GP (RGPE; Feurer, Letham & Bakshy 2018):

- every source (an object, with one or more finished runs: points, scores and the bounds they
  ran in, :class:`SourceRun`) gets one :class:`~coordinator.bo.gp.MaternProductGP`, fitted once
  on all its runs' points mapped into the target's unit cube;
- before each infill proposal the weight of every model is measured **on the target's own
  evaluations**: ``n_samples`` joint posterior draws of each source GP at the target's points and
  leave-one-out draws of the target GP are scored by their ranking loss (misranked pairs of the
  target's observed scores); a model's weight is the fraction of draws in which it has the least
  loss (ties split). A source whose median loss exceeds the 95th percentile of the target's loss
  gets weight 0 (RGPE's weight-dilution rule);
- the ensemble posterior ``μ = Σ wᵢ μᵢ``, ``s² = Σ wᵢ² sᵢ²`` (latent, each model in its own
  standardised units) plus the target's nugget feeds the engine's criterion (EQI by default,
  ``BOConfig.infill_criterion``), maximised by the engine's CMA-ES;
- **source-informed initial design** (``TransferConfig.eager()``; off by default): ``n_seed`` of
  the ``n_init`` initial points are the sources' best points (best posterior mean of their own
  GP among their evaluated points, distinct), shared among the sources in turn, and
  ``n_box_init`` a maximin LHS inside the sources' boxes; the rest is the engine's maximin LHS;
- **trust-gated box** (eager; ``TransferConfig.box``): while a source's weight is ≥
  ``box_trust`` *and* the target's best observed point lies inside that source's box of good
  points, beating every target point outside it, the criterion is maximised inside that box only;
- the final point is the engine's (best target-GP mean among the evaluated points;
  ``final_model="ensemble"``: the ensemble's mean).

The default is the ensemble alone: on synthetic siblings (docs/transfer.md) seeding the design
gained most where the sources transfer and lost most where a source's optimum is only a
secondary peak of the target's (the run locks there), while the ensemble alone never lost.

As the target's data stop confirming the sources, their weights go to 0 and the run is plain BO:
the target GP alone, the same criterion, the same optimiser. :attr:`TransferRun.trust` records
every weight measured (per iteration), :attr:`TransferRun.sources` what each source contributed
and what was dropped from it and why.

No farm, no DuckDB, no clock: the objective is whatever the caller evaluates between ``ask`` and
``tell`` (docs/api.md, "Transfer BO"). The engine's hooks used: ``BORun._infill_points`` and
``BORun._choose_final`` (overridden), ``_fit``, ``_training_data``, ``_cma_settings``,
``_unit_to_raw`` and the run's Generator ``_rng``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.linalg import LinAlgError, cholesky

from coordinator.bo import BOConfig, BORun
from coordinator.bo.eqi import log_ei, log_eqi, quantile_min
from coordinator.bo.gp import GPPrior, MaternProductGP, matern32_product_corr
from coordinator.bo.infill import maximise
from coordinator.bo.design import maximin_lhs
from coordinator.bo.run import _decode_rng, _encode_rng, _one_blas_thread
from coordinator.meta.bounds import reduce_bounds
from shared.errors import BOError, ConfigError, InsufficientDataError, SearchSpaceError
from shared.space import SearchSpace

Bounds = Mapping[str, tuple[float, float]]
TARGET = "target"  # the key of the target model in weight dicts
TRANSFER_STATE_VERSION = 1

__all__ = ["TARGET", "SourceRun", "SourceSummary", "TransferConfig", "TransferRun", "ranking_weights"]


# -- inputs --------------------------------------------------------------------------------
@dataclass(frozen=True)
class SourceRun:
    """One finished run of a source problem (an object whose landscape may resemble the target's).

    ``source``: the source's name; runs with the same name share one GP. ``points``: ``(n, d)``
    raw units in the order of the target space's names, or a sequence of dicts keyed by name
    (e.g. ``BORun.observations``' ``params``); ``scores``: ``(n,)`` observed scores (search
    iterations, not the final repeats); ``bounds``: the box the run searched in (``None``: the
    target's space), used to check the points.
    """

    source: str
    points: Any
    scores: Any
    bounds: Bounds | None = None

    @classmethod
    def from_run(cls, source: str, run: BORun) -> SourceRun:
        """A finished (or running) ``BORun``'s told, non-imputed search iterations."""
        obs = [o for o in run.observations if not o["imputed"]]
        return cls(source, [o["params"] for o in obs], [o["score"] for o in obs], run.space.bounds())


@dataclass
class SourceSummary:
    """What one source contributed: its runs, points used, points dropped and why, its seeds."""

    name: str
    n_runs: int
    n_points: int
    dropped: dict[str, int] = field(default_factory=dict)
    used: bool = True
    reason: str | None = None
    seed_points: list[dict[str, float]] = field(default_factory=list)
    box: dict[str, tuple[float, float]] | None = None
    box_kind: str | None = None
    box_points: list[dict[str, float]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name, "n_runs": self.n_runs, "n_points": self.n_points,
            "dropped": dict(self.dropped), "used": self.used, "reason": self.reason,
            "seed_points": [dict(p) for p in self.seed_points],
            "box": None if self.box is None else {k: [lo, hi] for k, (lo, hi) in self.box.items()},
            "box_kind": self.box_kind, "box_points": [dict(p) for p in self.box_points],
        }


class TransferConfig(BaseModel):
    """Settings of the transfer (the BO settings stay in :class:`coordinator.bo.BOConfig`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_seed: int = Field(0, ge=0, description="initial points taken from the sources' best points "
                        "(eager: 3; measured: a large gain where the sources transfer, a large loss "
                        "where a source's optimum is a secondary one of the target's, docs/transfer.md)")
    n_samples: int = Field(256, ge=8, description="posterior draws per model for the ranking loss")
    dilution: bool = Field(True, description="RGPE's rule: drop a source whose median loss > target's 95th pct")
    min_target: int = Field(3, ge=2, description="target points before the target model gets a weight")
    n_box_init: int = Field(0, ge=0, description="initial points drawn (maximin LHS) inside the sources' boxes (eager: 3)")
    box: bool = Field(False, description="trust-gated box: search inside the trusted source's box (eager: on)")
    box_kind: Literal["dvdm", "top"] = Field(
        "dvdm", description="a source's box: 'dvdm' the paper's reduction of its pooled runs (falls "
        "back to 'top' when its runs used different bounds or are too few), 'top' the bounding box "
        "of its best box_top_fraction points widened by box_margin")
    box_trust: float = Field(0.25, gt=0.0, le=1.0, description="weight a source needs for its box")
    box_top_fraction: float = Field(0.35, gt=0.0, le=1.0, description="source points that make a 'top' box")
    box_margin: float = Field(0.1, ge=0.0, description="'top' box widened by this fraction of its width per side")
    final_model: Literal["ensemble", "target"] = Field(
        "target", description="which posterior mean picks the final point among the evaluated ones "
        "('ensemble' measured worse: a source still weighted at the end can prefer its own seeds)")
    min_source_points: int = Field(5, ge=2, description="a source with fewer usable points is skipped")
    max_source_points: int = Field(200, ge=5, description="more points per source: the best half + a random rest")
    seed_min_distance: float = Field(0.1, ge=0.0, description="unit-cube distance between seed points")

    @classmethod
    def eager(cls, **overrides: Any) -> TransferConfig:
        """The sources in the initial design and the search too: 3 seed points, 3 points inside
        the sources' boxes, the trust-gated box. Faster where the sources transfer; where a
        source's optimum is only a secondary peak of the target's it locks the run there
        (measured in docs/transfer.md). The default (``TransferConfig()``) is the ensemble alone."""
        return cls(**{"n_seed": 3, "n_box_init": 3, "box": True, **overrides})


# -- ranking loss and weights (pure) ---------------------------------------------------------------
def _pair_losses(F: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Misranked ordered pairs per draw: ``F: (S, n)`` draws of a source at the target points.
    Pairs of equal observed scores carry no order and are not counted (binomial scores tie often,
    at 0 % above all)."""
    yl = y[:, None] < y[None, :]
    fl = F[:, :, None] < F[:, None, :]
    informative = y[:, None] != y[None, :]
    return np.sum((fl ^ yl[None]) & informative[None], axis=(1, 2))


def _loo_losses(F: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Target model: ``F: (S, n)`` leave-one-out draws at each point, compared with the others'
    observed y (RGPE's target loss); equal-score pairs are not counted."""
    yl = y[:, None] < y[None, :]
    fl = F[:, :, None] < y[None, None, :]
    informative = y[:, None] != y[None, :]
    return np.sum((fl ^ yl[None]) & informative[None], axis=(1, 2))


def ranking_weights(losses: np.ndarray, target_index: int | None, dilution: bool = True) -> np.ndarray:
    """RGPE weights from ``losses: (M, S)`` (models × draws): for each draw, the models with the
    least loss share it; weight = share / S. With ``dilution`` and a target model at
    ``target_index``, a model whose median loss exceeds the target's 95th percentile is excluded.
    """
    losses = np.asarray(losses, dtype=float)
    M, S = losses.shape
    keep = np.ones(M, dtype=bool)
    if dilution and target_index is not None:
        thr = float(np.percentile(losses[target_index], 95))
        med = np.median(losses, axis=1)
        keep = med <= thr
        keep[target_index] = True
    L = np.where(keep[:, None], losses, np.inf)
    best = L.min(axis=0)
    win = L == best[None, :]
    return (win / win.sum(axis=0, keepdims=True)).sum(axis=1) / S


# -- the run -------------------------------------------------------------------------------------
@dataclass
class _Source:
    name: str
    gp: MaternProductGP
    U: np.ndarray  # (n, d) target unit cube
    y: np.ndarray  # (n,) = -score
    box_u: tuple[np.ndarray, np.ndarray]  # (lo, hi) in the target unit cube


class TransferRun(BORun):
    """A BO run over ``space`` that transfers from ``sources`` (see the module docstring).

    Parameters
    ----------
    space, config, seed:
        As :class:`coordinator.bo.BORun`; ``seed`` also seeds (through a second Generator derived
        from it) the source GPs' fits, the box points and the ranking-loss draws, so the run's
        own Generator is consumed exactly as a BORun's: with every weight on the target the
        proposals are a BORun's with the same seed points.
    sources:
        :class:`SourceRun` objects (any number of runs per source name). An empty list is plain
        BO with the target GP alone (and says so in :attr:`sources`).
    transfer:
        :class:`TransferConfig`.
    """

    def __init__(
        self,
        space: SearchSpace,
        sources: Sequence[SourceRun],
        config: BOConfig | None = None,
        transfer: TransferConfig | None = None,
        seed: int = 0,
    ) -> None:
        transfer = TransferConfig() if transfer is None else transfer
        if not isinstance(transfer, TransferConfig):
            raise ConfigError(f"transfer must be a TransferConfig, got {type(transfer).__name__}")
        if isinstance(sources, SourceRun) or not isinstance(sources, Sequence):
            raise ConfigError("sources must be a sequence of SourceRun")
        if not isinstance(space, SearchSpace):
            raise ConfigError(f"space must be a shared.space.SearchSpace, got {type(space).__name__}")
        cfg = BOConfig() if config is None else config
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed must be a non-negative int, got {seed!r}")
        self._set_up_transfer(space, sources, cfg, transfer, int(seed))
        super().__init__(space, cfg, seed=seed, seed_points=self._seeds_made)
        self._trust: list[dict[str, Any]] = []

    def _set_up_transfer(
        self, space: SearchSpace, sources: Sequence[SourceRun], cfg: BOConfig, tc: TransferConfig, seed: int
    ) -> None:
        """Source GPs, seed points and box points, from a Generator of their own (derived from the
        seed) so the run's own stream is the one a BORun with these seed points would use."""
        self.transfer = tc
        src_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E57]))
        self._sources, self._summaries = _build_sources(space, sources, cfg, tc, src_rng)
        self._source_inputs = [_source_doc(space, r) for r in sources]
        seeds = self._choose_seeds(space, min(tc.n_seed, cfg.n_init))
        seeds += self._box_points(space, min(tc.n_box_init, cfg.n_init - len(seeds)), cfg, src_rng)
        self._seeds_made = seeds
        self._draw_rng = src_rng  # the ranking-loss draws: the run's own stream stays a BORun's

    # -- public views ------------------------------------------------------------------------
    @property
    def sources(self) -> list[SourceSummary]:
        """One summary per source name (in input order), used or skipped with the reason."""
        return list(self._summaries)

    @property
    def trust(self) -> list[dict[str, Any]]:
        """Every weight measurement, in order: ``{phase, n_target, weights, box}`` — ``phase``
        ``"infill"`` (one per infill proposal batch) or ``"final"`` (the final choice), ``n_target``
        the target evaluations it was measured on, ``weights`` ``{source: w, "target": w}`` (sum
        1), ``box`` the source whose box the search was confined to (None: the whole space)."""
        return [dict(t, weights=dict(t["weights"])) for t in self._trust]

    @property
    def weights(self) -> dict[str, float]:
        """The latest weights (before the first infill proposal: equal over the sources)."""
        if self._trust:
            return dict(self._trust[-1]["weights"])
        names = [s.name for s in self._sources]
        w = {n: 1.0 / len(names) for n in names} if names else {}
        w[TARGET] = 0.0 if names else 1.0
        return w

    # -- seeds ---------------------------------------------------------------------------------
    def _choose_seeds(self, space: SearchSpace, k: int) -> list[dict[str, float]]:
        """``k`` seed points: each source's evaluated points by its own GP's posterior mean (best
        first, at least ``seed_min_distance`` apart), taken from the sources in turn."""
        if k == 0 or not self._sources:
            return []
        ranked = []
        for s in self._sources:
            mu, _ = s.gp.predict(s.U)
            ranked.append([s.U[i] for i in np.argsort(mu, kind="stable")])
        chosen: list[np.ndarray] = []
        owner: list[int] = []
        pos = [0] * len(ranked)
        while len(chosen) < k and any(p < len(r) for p, r in zip(pos, ranked)):
            for j, r in enumerate(ranked):
                while pos[j] < len(r) and len(chosen) < k:
                    u = r[pos[j]]
                    pos[j] += 1
                    if all(np.linalg.norm(u - c) >= self.transfer.seed_min_distance for c in chosen):
                        chosen.append(u)
                        owner.append(j)
                        break
        out = []
        for u, j in zip(chosen, owner):
            p = dict(zip(space.names, (float(v) for v in space.from_unit(u))))
            p = space.validate_point(p, tol=1e-9 * float(np.max(space.upper - space.lower)))
            p = {n: min(max(p[n], space[n].lo), space[n].hi) for n in space.names}
            out.append(p)
            self._summaries_by_name()[self._sources[j].name].seed_points.append(p)
        return out

    def _box_points(
        self, space: SearchSpace, k: int, cfg: BOConfig, rng: np.random.Generator
    ) -> list[dict[str, float]]:
        """``k`` initial points inside the sources' boxes (shared in turn; per source a maximin
        LHS of its box), a hedge taken before any target data can judge the sources."""
        if k <= 0 or not self._sources:
            return []
        counts = [k // len(self._sources) + (1 if j < k % len(self._sources) else 0)
                  for j in range(len(self._sources))]
        out = []
        by_name = self._summaries_by_name()
        for src, m in zip(self._sources, counts):
            if m == 0:
                continue
            lo, hi = src.box_u
            V = maximin_lhs(m, space.dim, rng, n_candidates=cfg.lhs_candidates)
            for u in lo + V * (hi - lo):
                x = np.clip(space.from_unit(u), space.lower, space.upper)
                p = {n: float(v) for n, v in zip(space.names, x)}
                out.append(p)
                by_name[src.name].box_points.append(p)
        return out

    def _summaries_by_name(self) -> dict[str, SourceSummary]:
        return {s.name: s for s in self._summaries}

    # -- ensemble ------------------------------------------------------------------------------
    def _measure(self, gp: MaternProductGP, U: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Weights ``(len(sources) + 1,)`` (target last) measured on the target data ``(U, y)``."""
        n = U.shape[0]
        M = len(self._sources)
        if M == 0:
            return np.array([1.0])
        S = self.transfer.n_samples
        if n < 2:
            return np.concatenate([np.full(M, 1.0 / M), [0.0]])
        losses = []
        for s in self._sources:
            mean, cov = _latent_joint(s.gp, U)
            losses.append(_pair_losses(_draw(mean, cov, S, self._draw_rng), y))
        use_target = n >= self.transfer.min_target and not getattr(gp, "degenerate_", False)
        if use_target:
            losses.append(_loo_losses(_loo_draws(gp, S, self._draw_rng), (y - gp.y_mean_) / gp.y_sd_))
        w = ranking_weights(np.array(losses), M if use_target else None, self.transfer.dilution)
        return w if use_target else np.concatenate([w, [0.0]])

    def _ensemble(self, w: np.ndarray, target: Any, tau2: float) -> Any:
        """``posterior(X) -> (mean, noisy sd)`` of the ensemble, in standardised units."""
        models = [s.gp for s in self._sources] + [target]
        active = [(wi, m) for wi, m in zip(w, models) if wi > 0.0]

        def posterior(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            mu = np.zeros(X.shape[0])
            var = np.zeros(X.shape[0])
            for wi, m in active:
                mi, si = m.predict(X)
                lat = np.maximum(si * si - m.nugget_, 0.0) / m.y_sd_**2
                mu += wi * (mi - m.y_mean_) / m.y_sd_
                var += wi * wi * lat
            return mu, np.sqrt(var + tau2)

        return posterior

    def _record(self, phase: str, n: int, w: np.ndarray, box: str | None) -> None:
        names = [s.name for s in self._sources] + [TARGET]
        self._trust.append({"phase": phase, "n_target": int(n),
                            "weights": {k: float(v) for k, v in zip(names, w)}, "box": box})

    def _gate_box(self, w: np.ndarray, U: np.ndarray, y: np.ndarray) -> _Source | None:
        """The most trusted source whose box the target's data confirm, or None.

        A source qualifies with weight ≥ ``box_trust`` and when the target's best score inside its
        box beats (strictly) its best score outside (no point outside: confirmed)."""
        if not self.transfer.box or not self._sources:
            return None
        for i in np.argsort(-w[:-1], kind="stable"):
            if w[i] < self.transfer.box_trust:
                return None
            lo, hi = self._sources[i].box_u
            inside = np.all((U >= lo - 1e-12) & (U <= hi + 1e-12), axis=1)
            if inside.any() and (not (~inside).any() or y[inside].min() < y[~inside].min()):
                return self._sources[i]
        return None

    # -- BORun hooks ---------------------------------------------------------------------------
    def _infill_points(self, k: int) -> list[list[float]]:
        U, y, _ = self._training_data()
        gp = self._fit(U, y)
        w = self._measure(gp, U, y)
        tau2 = float(gp.nugget_) / gp.y_sd_**2
        box = self._gate_box(w, U, y)
        self._record("infill", U.shape[0], w, None if box is None else box.name)
        beta, z_eqi = self.config.beta, self.config.infill_criterion
        x_best = U[int(np.argmin(y))]
        believer_U = [self.space.to_unit(np.array(x)) for _, x in sorted(self._pending.items())]
        lo, hi = (np.zeros(self.space.dim), np.ones(self.space.dim)) if box is None else box.box_u
        out: list[list[float]] = []
        for _ in range(k):
            target = gp
            if believer_U:
                BU = np.array(believer_U)
                by, _ = gp.predict(BU)
                target = gp.condition(np.vstack([U, BU]), np.concatenate([y, by]))
            post = self._ensemble(w, target, tau2)
            mu_obs, s_obs = post(U)
            q_min = quantile_min(mu_obs, s_obs, beta)

            def crit(V: np.ndarray, post: Any = post, q_min: float = q_min) -> np.ndarray:
                X = lo + V * (hi - lo)
                mu, s = post(X)
                if z_eqi == "ei":
                    return log_ei(mu, np.sqrt(np.maximum(s * s - tau2, 0.0)), q_min)
                if self.config.eqi_sd == "latent":
                    s = np.sqrt(np.maximum(s * s - tau2, 0.0))
                return log_eqi(mu, s, q_min, tau2, beta, self.config.eqi_variant)

            start = np.clip((x_best - lo) / (hi - lo), 0.0, 1.0)
            res = maximise(crit, start, self._rng, self._cma_settings())
            u = np.clip(lo + res.x * (hi - lo), 0.0, 1.0)
            out.append(self._unit_to_raw(u))
            believer_U.append(u)
        return out

    def _choose_final(self) -> None:
        if self.transfer.final_model == "target" or not self._sources:
            super()._choose_final()
            return
        U, y, imputed = self._training_data()
        its = np.array(sorted(self._obs))
        if np.all(imputed):
            super()._choose_final()  # aborts with the engine's reason
            return
        with _one_blas_thread():
            gp = self._fit(U, y)
            w = self._measure(gp, U, y)
            self._record("final", U.shape[0], w, None)
            mu, _ = self._ensemble(w, gp, float(gp.nugget_) / gp.y_sd_**2)(U)
        mu = np.where(imputed, np.inf, mu)
        best = float(np.min(mu))
        ties = np.flatnonzero(mu <= best + 1e-12 * max(1.0, abs(best)))
        kk = int(ties[0]) if ties.size == 1 else int(self._rng.choice(ties))
        self._final_iteration = int(its[kk])
        self._final_x = list(self._obs[self._final_iteration]["x"])
        self._next_iteration = self.config.n_search

    # -- state ---------------------------------------------------------------------------------
    def to_state(self) -> dict[str, Any]:
        """:meth:`BORun.to_state` plus ``"transfer"``: the transfer settings, the source runs as
        given (NaN scores as null), the ranking draws' Generator and the trust record. JSON-able."""
        state = super().to_state()
        state["transfer"] = {
            "version": TRANSFER_STATE_VERSION,
            "config": self.transfer.model_dump(mode="json"),
            "sources": [dict(r) for r in self._source_inputs],
            "draw_rng": _encode_rng(self._draw_rng),
            "trust": self.trust,
        }
        return state

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> TransferRun:
        """Rebuild a run from :meth:`to_state`'s dict: the engine's part as :meth:`BORun.from_state`,
        the source GPs refitted from the stored sources with the run's seed (so, bit for bit, the
        same fits), the draws' Generator restored. A restored run proposes what the uninterrupted
        one would; a state without ``"transfer"`` raises :class:`BOError`."""
        doc = state.get("transfer") if isinstance(state, Mapping) else None
        if not isinstance(doc, Mapping) or doc.get("version") != TRANSFER_STATE_VERSION:
            raise BOError(
                "not a TransferRun state (no 'transfer' part of version "
                f"{TRANSFER_STATE_VERSION}); a plain BO state is restored with BORun.from_state")
        run = super().from_state(state)
        assert isinstance(run, TransferRun)
        try:
            tc = TransferConfig.model_validate(doc["config"])
            inputs = [SourceRun(r["source"], r["points"],
                                [np.nan if v is None else float(v) for v in r["scores"]],
                                None if r["bounds"] is None else {k: (float(a), float(b)) for k, (a, b) in r["bounds"].items()})
                      for r in doc["sources"]]
            run._set_up_transfer(run.space, inputs, run.config, tc, run.seed)
            n_seed = run._n_seed_points
            if len(run._seeds_made) != n_seed or not np.allclose(
                    np.array([[p[n] for n in run.space.names] for p in run._seeds_made]).reshape(-1, run.space.dim),
                    np.array(run._design[:n_seed]).reshape(-1, run.space.dim), rtol=0, atol=1e-12):
                raise ValueError("the stored sources do not give the stored seed points")
            run._draw_rng = _decode_rng(doc["draw_rng"])
            run._trust = [dict(t, weights=dict(t["weights"])) for t in doc["trust"]]
        except (KeyError, TypeError, ValueError, ConfigError) as e:
            raise BOError(f"corrupt TransferRun state ({type(e).__name__}: {e})") from e
        return run


# -- helpers ---------------------------------------------------------------------------------------
def _latent_joint(gp: MaternProductGP, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint posterior of the latent function at ``X: (n, d)``, in ``gp``'s standardised units."""
    rho = gp.cross_corr(X)
    mean = gp.beta_s_ + gp.alpha_ * (rho @ gp.a_)
    V = rho @ gp.LinvT_
    A = np.abs((X * gp.c_)[:, None, :] - (X * gp.c_)[None, :, :])
    R = matern32_product_corr(A)
    cov = gp.v_s_ * (gp.alpha_ * R - gp.alpha_**2 * (V @ V.T))
    return mean, 0.5 * (cov + cov.T)


def _draw(mean: np.ndarray, cov: np.ndarray, S: int, rng: np.random.Generator) -> np.ndarray:
    """``(S, n)`` draws of N(mean, cov) (jitter grows until the Cholesky succeeds)."""
    n = mean.shape[0]
    jitter = 1e-10 * max(1.0, float(np.max(np.diag(cov))))
    for _ in range(8):
        try:
            L = cholesky(cov + jitter * np.eye(n), lower=True, check_finite=False)
            break
        except LinAlgError:
            jitter *= 100.0
    else:  # pragma: no cover - covariance of a fitted GP is PSD up to rounding
        vals, vecs = np.linalg.eigh(cov)
        L = vecs * np.sqrt(np.maximum(vals, 0.0))
    return mean[None, :] + rng.standard_normal((S, n)) @ L.T


def _loo_draws(gp: MaternProductGP, S: int, rng: np.random.Generator) -> np.ndarray:
    """``(S, n)`` leave-one-out draws of the target GP (noisy observation, standardised units),
    closed form with the fitted hyperparameters: ``μ₋ⱼ = yⱼ − [K⁻¹r]ⱼ/[K⁻¹]ⱼⱼ``, ``σ²₋ⱼ = v/[K⁻¹]ⱼⱼ``."""
    Kinv_diag = np.einsum("ij,ij->i", gp.LinvT_, gp.LinvT_)
    mu = gp.ys_train_ - gp.a_ / Kinv_diag
    sd = np.sqrt(gp.v_s_ / Kinv_diag)
    return mu[None, :] + sd[None, :] * rng.standard_normal((S, mu.shape[0]))


def _build_sources(
    space: SearchSpace,
    runs: Sequence[SourceRun],
    cfg: BOConfig,
    tc: TransferConfig,
    rng: np.random.Generator,
) -> tuple[list[_Source], list[SourceSummary]]:
    """Validate the source runs, group them by name, fit one GP per source with enough points."""
    if isinstance(runs, SourceRun) or not isinstance(runs, Sequence):
        raise ConfigError("sources must be a sequence of SourceRun")
    groups: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, tuple[float, float]]]]] = {}
    dropped: dict[str, dict[str, int]] = {}
    for r in runs:
        if not isinstance(r, SourceRun):
            raise ConfigError(f"every source must be a SourceRun, got {type(r).__name__}")
        if not isinstance(r.source, str) or not r.source or r.source == TARGET:
            raise ConfigError(f"a source needs a non-empty name other than {TARGET!r}, got {r.source!r}")
        X = _points_array(space, r.points, r.source)
        s = np.asarray(r.scores, dtype=float).reshape(-1)
        if s.shape[0] != X.shape[0]:
            raise ConfigError(f"source {r.source!r}: {X.shape[0]} points but {s.shape[0]} scores")
        d = dropped.setdefault(r.source, {})
        groups.setdefault(r.source, [])
        ok = np.isfinite(s)
        if (~ok).any():
            d["non-finite score"] = d.get("non-finite score", 0) + int((~ok).sum())
        if r.bounds is not None:
            run_space = SearchSpace.from_bounds(dict(r.bounds))
            if run_space.names != space.names:
                raise SearchSpaceError(
                    f"source {r.source!r}: its bounds name {list(run_space.names)}, the target space "
                    f"{list(space.names)}")
            tol = 1e-9 * (run_space.upper - run_space.lower)
            inside_run = np.all((X >= run_space.lower - tol) & (X <= run_space.upper + tol), axis=1)
            if (~inside_run & ok).any():
                raise SearchSpaceError(
                    f"source {r.source!r}: {int((~inside_run & ok).sum())} points lie outside the "
                    "bounds the run says it searched in")
        tol = 1e-9 * (space.upper - space.lower)
        inside = np.all((X >= space.lower - tol) & (X <= space.upper + tol), axis=1)
        if (ok & ~inside).any():
            d["outside the target space"] = d.get("outside the target space", 0) + int((ok & ~inside).sum())
        keep = ok & inside
        run_b = space.bounds() if r.bounds is None else {k: (float(a), float(b)) for k, (a, b) in r.bounds.items()}
        groups[r.source].append((np.clip(space.to_unit(X[keep]), 0.0, 1.0), s[keep], X[keep], run_b))
    sources: list[_Source] = []
    summaries: list[SourceSummary] = []
    prior = None
    if cfg.gp_fit == "map":
        prior = GPPrior(cfg.gp_theta_prior_loc, cfg.gp_theta_prior_scale, cfg.gp_noise_prior_loc,
                        cfg.gp_noise_prior_scale)
    for name, parts in groups.items():
        U = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, space.dim))
        sc = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0)
        summ = SourceSummary(name=name, n_runs=len(parts), n_points=int(U.shape[0]), dropped=dropped[name])
        summaries.append(summ)
        if U.shape[0] < tc.min_source_points:
            summ.used, summ.reason = False, (
                f"{U.shape[0]} usable points, fewer than min_source_points = {tc.min_source_points}")
            continue
        if not np.ptp(sc) > 0.0:
            summ.used, summ.reason = False, "every score is equal: the source ranks nothing"
            continue
        blo, bhi, summ.box_kind = _source_box(space, parts, U, sc, tc, rng)
        if U.shape[0] > tc.max_source_points:
            order = np.argsort(-sc, kind="stable")
            half = tc.max_source_points // 2
            rest = rng.choice(order[half:], tc.max_source_points - half, replace=False)
            idx = np.sort(np.concatenate([order[:half], rest]))
            summ.dropped["subsampled (max_source_points)"] = int(U.shape[0] - idx.size)
            U, sc = U[idx], sc[idx]
            summ.n_points = int(U.shape[0])
        with _one_blas_thread():
            gp = MaternProductGP(n_starts=cfg.n_restarts, random_state=rng, prior=prior,
                                 theta_upper=cfg.gp_theta_upper).fit(U, -sc)
        rlo, rhi = space.from_unit(blo), space.from_unit(bhi)
        summ.box = {n: (float(a), float(b)) for n, a, b in zip(space.names, rlo, rhi)}
        sources.append(_Source(name=name, gp=gp, U=U, y=-sc, box_u=(blo, bhi)))
    return sources, summaries


def _source_box(
    space: SearchSpace,
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, tuple[float, float]]]],
    U: np.ndarray,
    sc: np.ndarray,
    tc: TransferConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, str]:
    """A source's box of good points in the target unit cube, and which kind it is."""
    if tc.box_kind == "dvdm" and len({tuple(sorted(p[3].items())) for p in parts}) == 1:
        run_space = SearchSpace.from_bounds(parts[0][3])
        X = np.concatenate([p[2] for p in parts])
        try:
            red = reduce_bounds(run_space.to_unit(X), sc, run_space, rng=int(rng.integers(0, 2**31 - 1)))
        except InsufficientDataError:
            pass
        else:
            lo = np.clip(space.to_unit(red.space.lower), 0.0, 1.0)
            hi = np.clip(space.to_unit(red.space.upper), 0.0, 1.0)
            if np.all(hi > lo):
                return lo, hi, "dvdm"
    top = np.argsort(-sc, kind="stable")[: max(2, int(math.floor(tc.box_top_fraction * sc.size)))]
    blo, bhi = U[top].min(axis=0), U[top].max(axis=0)
    wdt = np.maximum(bhi - blo, 0.05)
    mid = 0.5 * (blo + bhi)
    blo = np.clip(np.minimum(blo, mid - wdt / 2) - tc.box_margin * wdt, 0.0, 1.0)
    bhi = np.clip(np.maximum(bhi, mid + wdt / 2) + tc.box_margin * wdt, 0.0, 1.0)
    return blo, bhi, "top"


def _source_doc(space: SearchSpace, r: SourceRun) -> dict[str, Any]:
    """A validated source run as JSON (points in the space's order, NaN scores as null)."""
    X = _points_array(space, r.points, r.source)
    return {
        "source": r.source,
        "points": [[float(v) for v in x] for x in X],
        "scores": [None if not math.isfinite(v) else float(v) for v in np.asarray(r.scores, dtype=float).reshape(-1)],
        "bounds": None if r.bounds is None else {k: [float(a), float(b)] for k, (a, b) in r.bounds.items()},
    }


def _points_array(space: SearchSpace, points: Any, name: str) -> np.ndarray:
    if isinstance(points, np.ndarray) or (len(points) and not isinstance(points[0], Mapping)):
        X = np.asarray(points, dtype=float)
        if X.ndim != 2 or X.shape[1] != space.dim:
            raise ConfigError(f"source {name!r}: points must be (n, {space.dim}) in the order "
                              f"{list(space.names)}, got shape {X.shape}")
    else:
        rows = []
        for p in points:
            if set(p) != set(space.names):
                raise SearchSpaceError(f"source {name!r}: a point names {sorted(p)}, the space "
                                       f"{list(space.names)}")
            rows.append([float(p[n]) for n in space.names])
        X = np.array(rows, dtype=float).reshape(-1, space.dim)
    if not np.all(np.isfinite(X)):
        raise ConfigError(f"source {name!r}: points must be finite")
    return X
