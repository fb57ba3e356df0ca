"""One Bayesian-optimisation run as a pure ask/tell state machine (no I/O, no clock).

``BORun(space, config, seed)`` proposes points with :meth:`BORun.ask`, learns scores with
:meth:`BORun.tell` / :meth:`BORun.tell_failure`, and walks the phases
``INITIAL -> INFILL -> FINAL -> DONE`` (or ``ABORTED``). Iterations are numbered from 0 across
all phases: initial ``0..n_init-1``, infill ``n_init..n_search-1``, final
``n_search..n_total-1`` (the final ones repeat one point). The whole state, the numpy
Generator's included, round-trips through :meth:`to_state` / :meth:`from_state` (a JSON-able
dict), and a restored run proposes bit for bit what the uninterrupted run would.

Internally the objective is minimised as ``y = −score`` and points live in the unit cube of
the run's space; proposals and results are in raw units.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from coordinator.bo.config import ALLOWED_TRANSITIONS, BOConfig, Phase, Proposal, RunResult
from coordinator.bo.design import maximin_lhs
from coordinator.bo.eqi import LogEQI, log_ei, quantile_min
from coordinator.bo.gp import GPPrior, MaternProductGP, SklearnARDGP
from coordinator.bo.infill import CMASettings, maximise
from shared.errors import BOError, ConfigError, InvalidTellError, RunAbortedError, RunFinishedError
from shared.space import SearchSpace

STATE_VERSION = 5
# Config fields added since an older state version, with the value a run of that version used:
# a restored run keeps behaving as it did (version 2 made the MAP fit the default; version 3 the
# cheaper infill search: one IPOP restart, clipping, a 5 % plateau; version 4 added the EI
# option, EQI staying the default; version 5 the cheaper proposals of issue 18: a 7-generation
# plateau, local IPOP restarts, a 1e-4 L-BFGS-B ftol). A version-v state holds none of the fields
# added after v.
_ADDED_CONFIG: dict[int, dict[str, Any]] = {
    2: {"gp_fit": "ml", "cma_snap_bounds": 0.0},
    3: {"cma_restart_only_best": False},  # and cma_max_resampling / cma_tol_fun: stored since v1
    4: {"infill_criterion": "eqi"},
    5: {"cma_tol_fun_gens": 10, "cma_restart_sigma": None, "gp_ftol": 2.220446049250313e-09},
}
_BLAS: list[Any] = []  # lazily created threadpoolctl controller (a cache of library handles)


def _one_blas_thread() -> Any:
    """Context manager: BLAS on one thread. The GP's matrices are tiny (n ≤ ~100); threaded
    OpenBLAS only adds overhead there (measured 10x CPU time on a loaded 2-core machine)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")
_ROUND_TOL = 1e-9  # relative; a unit-cube point mapped to raw units may overshoot by float dust


def _encode_rng(rng: np.random.Generator) -> dict[str, Any]:
    st = rng.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        raise BOError(f"only PCG64 generators can be saved, got {st.get('bit_generator')}")
    # 128-bit ints as hex strings: JSON readers other than Python's lose precision on big ints
    return {
        "bit_generator": "PCG64",
        "state": format(st["state"]["state"], "x"),
        "inc": format(st["state"]["inc"], "x"),
        "has_uint32": int(st["has_uint32"]),
        "uinteger": int(st["uinteger"]),
    }


def _decode_rng(doc: Mapping[str, Any]) -> np.random.Generator:
    rng = np.random.Generator(np.random.PCG64())
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": int(doc["state"], 16), "inc": int(doc["inc"], 16)},
        "has_uint32": int(doc["has_uint32"]),
        "uinteger": int(doc["uinteger"]),
    }
    return rng


class BORun:
    """One optimisation run over ``space`` (maximising a score in ``[score_min, score_max]``).

    Parameters
    ----------
    space:
        The run's box (the default space or a reduced one).
    config:
        :class:`BOConfig`; defaults to the paper's protocol.
    seed:
        Int seed of the run's ``numpy.random.Generator`` (PCG64); every random choice (design,
        GP starts, CMA-ES seeds, ties) is drawn from it.
    seed_points:
        Transfer learning: raw-unit points (dicts keyed by parameter name) evaluated first; they
        count toward the ``n_init`` initial points, the rest is a maximin LHS around them.
    """

    def __init__(
        self,
        space: SearchSpace,
        config: BOConfig | None = None,
        seed: int = 0,
        seed_points: Sequence[Mapping[str, float]] | None = None,
    ) -> None:
        if not isinstance(space, SearchSpace):
            raise ConfigError(f"space must be a shared.space.SearchSpace, got {type(space).__name__}")
        config = BOConfig() if config is None else config
        if not isinstance(config, BOConfig):
            raise ConfigError(f"config must be a BOConfig, got {type(config).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"seed must be a non-negative int, got {seed!r}")
        self.space = space
        self.config = config
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        seeds = [space.point_to_array(p) for p in (seed_points or [])]  # raises SearchSpaceError
        if len(seeds) > config.n_init:
            raise ConfigError(
                f"{len(seeds)} seed points but n_init = {config.n_init}; seed points count toward "
                "the initial design, so pass at most n_init of them or raise n_init"
            )
        fixed_u = space.to_unit(np.array(seeds).reshape(-1, space.dim))
        new_u = maximin_lhs(
            config.n_init, space.dim, self._rng, n_candidates=config.lhs_candidates, fixed=fixed_u
        )
        design = [np.asarray(s, dtype=float) for s in seeds] + [self._unit_to_raw(u) for u in new_u]
        self._design: list[list[float]] = [[float(v) for v in x] for x in design]
        self._n_seed_points = len(seeds)
        self._phase = Phase.INITIAL
        self._next_iteration = 0
        self._pending: dict[int, list[float]] = {}  # iteration -> raw point
        self._repropose: list[int] = []  # iterations whose failed evaluation must be re-proposed
        self._obs: dict[int, dict[str, Any]] = {}  # search iteration -> {x, score, imputed}
        self._final_x: list[float] | None = None
        self._final_iteration: int | None = None  # the search iteration chosen
        self._final_scores: dict[int, float] = {}
        self._failures: list[dict[str, Any]] = []
        self._abort_reason: str | None = None
        self._gp_hyper: list[float] | None = None  # last fit's [θ.., α] (warm start)

    # -- public views ---------------------------------------------------------------------
    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def done(self) -> bool:
        """True once the run takes no more asks or tells (``DONE`` or ``ABORTED``)."""
        return self._phase.is_finished()

    @property
    def pending(self) -> list[Proposal]:
        """Proposals asked and not yet told, by iteration."""
        return [self._proposal(i, x) for i, x in sorted(self._pending.items())]

    @property
    def failures(self) -> list[dict[str, Any]]:
        """Every failure told: ``{iteration, phase, reason, action, params}`` in order."""
        return [dict(f) for f in self._failures]

    @property
    def abort_reason(self) -> str | None:
        return self._abort_reason

    @property
    def observations(self) -> list[dict[str, Any]]:
        """Search iterations told so far: ``{iteration, params, score, imputed}`` by iteration."""
        return [
            {
                "iteration": i,
                "params": dict(zip(self.space.names, o["x"])),
                "score": o["score"],
                "imputed": o["imputed"],
            }
            for i, o in sorted(self._obs.items())
        ]

    @property
    def result(self) -> RunResult:
        """The finished run's result; raises while running, :class:`RunAbortedError` if aborted."""
        if self._phase is Phase.ABORTED:
            raise RunAbortedError(f"the run was aborted ({self._abort_reason}); it has no result")
        if self._phase is not Phase.DONE:
            raise BOError(
                f"the run is in phase {self._phase.value!r}; its result exists once run.done is "
                f"True ({len(self._final_scores)}/{self.config.n_final} final evaluations told)"
            )
        assert self._final_x is not None and self._final_iteration is not None  # invariant of DONE
        scores = [self._final_scores[i] for i in sorted(self._final_scores)]
        return RunResult(
            best_params=dict(zip(self.space.names, self._final_x)),
            final_scores=scores,
            final_mean=float(np.mean(scores)),
            best_iteration=self._final_iteration,
        )

    # -- ask --------------------------------------------------------------------------------
    def ask(self, n: int = 1) -> list[Proposal]:
        """Up to ``n`` new proposals; ``[]`` means: wait for pending tells.

        Initial design points first; in the infill phase the first point maximises EQI and
        extra points come from the kriging believer (pending points fantasised at the posterior
        mean); in the final phase the chosen point, once per remaining final evaluation.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise BOError(f"ask(n) needs a positive int n, got {n!r}")
        self._check_running("ask")
        out: list[Proposal] = []
        if self._phase is Phase.INITIAL:
            for it in self._take_iterations(n, limit=self.config.n_init):
                x = self._design[it]
                out.append(self._issue(it, x))
        elif self._phase is Phase.INFILL:
            its = self._take_iterations(n, limit=self.config.n_search)
            if its:
                with _one_blas_thread():
                    points = self._infill_points(len(its))
                for it, x in zip(its, points):
                    out.append(self._issue(it, x))
        elif self._phase is Phase.FINAL:
            assert self._final_x is not None  # invariant of FINAL
            for it in self._take_iterations(n, limit=self.config.n_total):
                out.append(self._issue(it, self._final_x))
        return out

    def _take_iterations(self, n: int, limit: int) -> list[int]:
        """Iterations to propose now: re-proposals first, then fresh numbers below ``limit``."""
        its: list[int] = []
        while self._repropose and len(its) < n:
            its.append(self._repropose.pop(0))
        while len(its) < n and self._next_iteration < limit:
            its.append(self._next_iteration)
            self._next_iteration += 1
        return its

    def _issue(self, it: int, x: Sequence[float]) -> Proposal:
        self._pending[it] = [float(v) for v in x]
        return self._proposal(it, self._pending[it])

    def _proposal(self, it: int, x: Sequence[float]) -> Proposal:
        params = self.space.validate_point(dict(zip(self.space.names, x)))
        return Proposal(iteration=it, phase=self._phase_of(it), params=params)

    def _phase_of(self, it: int) -> Phase:
        if it < self.config.n_init:
            return Phase.INITIAL
        if it < self.config.n_search:
            return Phase.INFILL
        return Phase.FINAL

    # -- surrogate + infill -------------------------------------------------------------------
    def _training_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(U (n, d) unit cube, y (n,) = −score, imputed (n,) bool)`` of told search points."""
        items = sorted(self._obs.items())
        U = self.space.to_unit(np.array([o["x"] for _, o in items], dtype=float))
        y = -np.array([o["score"] for _, o in items], dtype=float)
        imputed = np.array([o["imputed"] for _, o in items], dtype=bool)
        return U, y, imputed

    def _fit(self, U: np.ndarray, y: np.ndarray) -> MaternProductGP | SklearnARDGP:
        cfg = self.config
        if cfg.kernel == "matern32":
            extra = None
            if cfg.gp_warm_start and self._gp_hyper is not None:
                extra = np.array(self._gp_hyper, dtype=float)[None, :]
            prior = None
            if cfg.gp_fit == "map":
                prior = GPPrior(
                    theta_loc=cfg.gp_theta_prior_loc,
                    theta_scale=cfg.gp_theta_prior_scale,
                    noise_loc=cfg.gp_noise_prior_loc,
                    noise_scale=cfg.gp_noise_prior_scale,
                )
            gp: MaternProductGP | SklearnARDGP = MaternProductGP(
                n_starts=cfg.n_restarts,
                random_state=self._rng,
                extra_starts=extra,
                prior=prior,
                theta_upper=cfg.gp_theta_upper,
                ftol=cfg.gp_ftol,
            ).fit(U, y)
            self._gp_hyper = [float(v) for v in gp.hyperparameters()]
            return gp
        if cfg.kernel == "sklearn_ard_matern":
            return SklearnARDGP(n_restarts=cfg.sklearn_restarts, random_state=self._rng).fit(U, y)
        raise ConfigError(f"unknown kernel {cfg.kernel!r}")  # pragma: no cover - pydantic checks

    def _cma_settings(self) -> CMASettings:
        c = self.config
        return CMASettings(
            sigma0=c.cma_sigma0,
            ipop_restarts=c.cma_ipop_restarts,
            random_starts=c.cma_random_starts,
            max_generations=c.cma_max_generations,
            tol_fun=c.cma_tol_fun,
            tol_x=c.cma_tol_x,
            max_resampling=c.cma_max_resampling,
            screen_size=c.cma_screen_size,
            snap_bounds=c.cma_snap_bounds,
            restart_only_best=c.cma_restart_only_best,
            tol_fun_gens=c.cma_tol_fun_gens,
            restart_sigma=c.cma_restart_sigma,
        )

    def _infill_points(self, k: int) -> list[list[float]]:
        """``k`` raw points: EQI maximisers, pending points fantasised (kriging believer)."""
        U, y, _ = self._training_data()
        gp = self._fit(U, y)
        tau2 = float(gp.nugget_)
        latent = self.config.eqi_sd == "latent"

        def posterior(model: Any, Xc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            mu, s = model.predict(Xc)  # sd of a noisy observation
            if latent:  # sd of the latent process (Picheny 2013's s_n)
                s = np.sqrt(np.maximum(s * s - tau2, 0.0))
            return mu, s

        mu_obs, s_obs = posterior(gp, U)
        q_min = quantile_min(mu_obs, s_obs, self.config.beta)
        i_best = int(np.argmin(y))  # best observed point: first CMA-ES start
        x_best = U[i_best]
        # points already pending (asked earlier, not told): fantasise them before proposing
        believer_U = [self.space.to_unit(np.array(x)) for _, x in sorted(self._pending.items())]
        log_eqi = LogEQI(q_min, tau2, self.config.beta, self.config.eqi_variant)  # = eqi.log_eqi
        out: list[list[float]] = []
        for _ in range(k):
            model = gp
            if believer_U:
                BU = np.array(believer_U)
                by, _ = gp.predict(BU)
                model = gp.condition(np.vstack([U, BU]), np.concatenate([y, by]))

            def crit(Xc: np.ndarray, model: Any = model) -> np.ndarray:
                if self.config.infill_criterion == "ei":
                    mu, s = model.predict(Xc)  # EI of the latent process: s_n² = s² − τ²
                    return log_ei(mu, np.sqrt(np.maximum(s * s - tau2, 0.0)), q_min)
                mu, s = posterior(model, Xc)
                return log_eqi(mu, s)

            res = maximise(crit, x_best, self._rng, self._cma_settings())
            out.append(self._unit_to_raw(res.x))
            believer_U.append(res.x)
        return out

    def _unit_to_raw(self, u: np.ndarray) -> list[float]:
        """Unit cube -> raw units; float dust past a bound (≤ 1e-9·width) snaps onto it."""
        u = np.asarray(u, dtype=float)
        if np.any(u < 0.0) or np.any(u > 1.0):
            raise BOError(f"internal error: unit-cube point outside [0, 1]: {u.tolist()}")
        x = self.space.from_unit(u)
        lo, hi = self.space.lower, self.space.upper
        tol = _ROUND_TOL * (hi - lo)
        x = np.where((x < lo) & (x >= lo - tol), lo, x)
        x = np.where((x > hi) & (x <= hi + tol), hi, x)
        return [float(v) for v in x]

    # -- tell -------------------------------------------------------------------------------
    def _check_running(self, what: str) -> None:
        if self._phase is Phase.ABORTED:
            raise RunFinishedError(f"cannot {what}: the run was aborted ({self._abort_reason})")
        if self._phase is Phase.DONE:
            raise RunFinishedError(f"cannot {what}: the run is done; read run.result")

    def _check_iteration(self, iteration: int) -> int:
        if isinstance(iteration, bool) or not isinstance(iteration, (int, np.integer)):
            raise InvalidTellError(f"iteration must be an int, got {iteration!r}")
        it = int(iteration)
        if it in self._pending:
            return it
        if it in self._obs or it in self._final_scores:
            raise InvalidTellError(f"iteration {it} was already told; each proposal is told once")
        if it in self._repropose:
            raise InvalidTellError(
                f"iteration {it} failed and waits to be re-proposed; ask() again and tell the new proposal"
            )
        pend = sorted(self._pending)
        raise InvalidTellError(f"iteration {it} was never asked (pending iterations: {pend})")

    def tell(self, iteration: int, score: float) -> None:
        """Record the score of a pending proposal; ``score`` in ``[score_min, score_max]``."""
        self._check_running("tell")
        it = self._check_iteration(iteration)
        try:
            s = float(score)
        except (TypeError, ValueError) as e:
            raise InvalidTellError(f"score for iteration {it} must be a number, got {score!r}") from e
        if not math.isfinite(s):
            raise InvalidTellError(
                f"score for iteration {it} is {s}; a failed evaluation must be told with "
                "tell_failure(iteration, reason)"
            )
        lo, hi = self.config.score_min, self.config.score_max
        if not lo <= s <= hi:
            raise InvalidTellError(f"score {s} for iteration {it} is outside [{lo}, {hi}]")
        x = self._pending.pop(it)
        if it < self.config.n_search:
            self._obs[it] = {"x": x, "score": s, "imputed": False}
        else:
            self._final_scores[it] = s
        self._advance()

    def tell_failure(self, iteration: int, reason: str) -> None:
        """Record that a pending proposal could not be evaluated; apply ``failure_policy``.

        ``repropose``: the iteration is proposed again (the same point in the initial and final
        phases, a freshly optimised point in the infill phase). ``impute_worst``: in the search
        phases the point gets the worst score observed so far (``score_min`` if none yet) and
        counts as evaluated; a final evaluation is re-proposed instead (imputing would fabricate
        the result). ``abort``: the run goes to ``ABORTED``. More than ``max_failures`` failures
        abort the run whatever the policy. Every failure is kept in :attr:`failures`.
        """
        self._check_running("tell a failure")
        it = self._check_iteration(iteration)
        if not isinstance(reason, str) or not reason.strip():
            raise InvalidTellError("tell_failure needs a non-empty reason string (what went wrong)")
        x = self._pending.pop(it)
        policy = self.config.failure_policy
        n_fail = len(self._failures) + 1
        if policy == "abort":
            action = "abort"
        elif n_fail > self.config.max_failures:
            action = "abort_max_failures"
        elif policy == "impute_worst" and it < self.config.n_search:
            action = "impute_worst"
        else:
            action = "repropose"
        self._failures.append(
            {"iteration": it, "phase": self._phase_of(it).value, "reason": reason, "action": action,
             "params": dict(zip(self.space.names, x))}
        )
        if action.startswith("abort"):
            why = f"evaluation of iteration {it} failed: {reason}"
            if action == "abort_max_failures":
                why = f"{n_fail} failures exceed max_failures = {self.config.max_failures}; last: {why}"
            self._abort_reason = why
            self._pending.clear()
            self._transition(Phase.ABORTED)
            return
        if action == "impute_worst":
            ok = [o["score"] for o in self._obs.values() if not o["imputed"]]
            worst = min(ok) if ok else self.config.score_min
            self._obs[it] = {"x": x, "score": float(worst), "imputed": True}
            self._advance()
        else:
            self._repropose.append(it)
            self._repropose.sort()

    # -- phases -------------------------------------------------------------------------------
    def _transition(self, to: Phase) -> None:
        if to not in ALLOWED_TRANSITIONS[self._phase]:
            raise BOError(f"impossible phase transition {self._phase.value} -> {to.value}")
        self._phase = to

    def _advance(self) -> None:
        cfg = self.config
        if self._phase is Phase.INITIAL and all(i in self._obs for i in range(cfg.n_init)):
            self._transition(Phase.INFILL if cfg.n_infill > 0 else Phase.FINAL)
            if self._phase is Phase.FINAL:
                self._choose_final()
        if self._phase is Phase.INFILL and all(i in self._obs for i in range(cfg.n_search)):
            self._transition(Phase.FINAL)
            self._choose_final()
        if self._phase is Phase.FINAL and len(self._final_scores) == cfg.n_final:
            self._transition(Phase.DONE)

    def _choose_final(self) -> None:
        """Refit; the evaluated (not imputed) point with the best posterior mean; ties by RNG."""
        U, y, imputed = self._training_data()
        its = np.array(sorted(self._obs))
        if np.all(imputed):
            self._abort_reason = "no search iteration succeeded; nothing to choose as the final point"
            self._transition(Phase.ABORTED)
            return
        with _one_blas_thread():
            gp = self._fit(U, y)
            mu, _ = gp.predict(U)
        mu = np.where(imputed, np.inf, mu)
        best = float(np.min(mu))
        ties = np.flatnonzero(mu <= best + 1e-12 * max(1.0, abs(best)))
        k = int(ties[0]) if ties.size == 1 else int(self._rng.choice(ties))
        self._final_iteration = int(its[k])
        self._final_x = list(self._obs[self._final_iteration]["x"])
        self._next_iteration = self.config.n_search

    # -- state ------------------------------------------------------------------------------
    def to_state(self) -> dict[str, Any]:
        """The whole run as a JSON-able dict (ints, floats, strings, lists, dicts)."""
        return {
            "version": STATE_VERSION,
            "space": [[p.name, p.lo, p.hi] for p in self.space.parameters],
            "config": self.config.model_dump(mode="json"),
            "seed": self.seed,
            "rng": _encode_rng(self._rng),
            "phase": self._phase.value,
            "design": [list(x) for x in self._design],
            "n_seed_points": self._n_seed_points,
            "next_iteration": self._next_iteration,
            "pending": [[i, list(x)] for i, x in sorted(self._pending.items())],
            "repropose": list(self._repropose),
            "observations": [
                [i, list(o["x"]), o["score"], o["imputed"]] for i, o in sorted(self._obs.items())
            ],
            "final_x": None if self._final_x is None else list(self._final_x),
            "final_iteration": self._final_iteration,
            "final_scores": [[i, s] for i, s in sorted(self._final_scores.items())],
            "failures": [dict(f) for f in self._failures],
            "abort_reason": self._abort_reason,
            "gp_hyper": None if self._gp_hyper is None else list(self._gp_hyper),
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> BORun:
        """Rebuild a run from :meth:`to_state`'s dict (e.g. after ``json.loads``)."""
        if not isinstance(state, Mapping) or state.get("version") not in range(1, STATE_VERSION + 1):
            got = state.get("version") if isinstance(state, Mapping) else type(state).__name__
            raise BOError(
                f"unsupported BO state version {got!r}; this code reads versions 1 to {STATE_VERSION}"
            )
        try:
            space = SearchSpace.from_bounds({n: (lo, hi) for n, lo, hi in state["space"]})
            cfg_doc = dict(state["config"])
            for added_in, old_values in _ADDED_CONFIG.items():
                if state["version"] < added_in:
                    extra = sorted(set(cfg_doc) & set(old_values))
                    if extra:
                        raise ValueError(
                            f"a version-{state['version']} state cannot hold the config fields {extra}"
                        )
                    cfg_doc.update(old_values)
            config = BOConfig.model_validate(cfg_doc)
            run = cls.__new__(cls)
            run.space = space
            run.config = config
            run.seed = int(state["seed"])
            run._rng = _decode_rng(state["rng"])
            run._phase = Phase(state["phase"])
            run._design = [[float(v) for v in x] for x in state["design"]]
            run._n_seed_points = int(state["n_seed_points"])
            run._next_iteration = int(state["next_iteration"])
            run._pending = {int(i): [float(v) for v in x] for i, x in state["pending"]}
            run._repropose = [int(i) for i in state["repropose"]]
            run._obs = {
                int(i): {"x": [float(v) for v in x], "score": float(s), "imputed": bool(imp)}
                for i, x, s, imp in state["observations"]
            }
            run._final_x = None if state["final_x"] is None else [float(v) for v in state["final_x"]]
            fi = state["final_iteration"]
            run._final_iteration = None if fi is None else int(fi)
            run._final_scores = {int(i): float(s) for i, s in state["final_scores"]}
            run._failures = [dict(f) for f in state["failures"]]
            run._abort_reason = state["abort_reason"]
            gh = state["gp_hyper"]
            run._gp_hyper = None if gh is None else [float(v) for v in gh]
        except (KeyError, TypeError, ValueError) as e:
            raise BOError(f"corrupt BO state ({type(e).__name__}: {e}); it must come from BORun.to_state()") from e
        return run
