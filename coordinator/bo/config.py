"""Configuration, phases and value objects of one optimisation run."""

from __future__ import annotations

import enum
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FailurePolicy = Literal["repropose", "impute_worst", "abort"]
Kernel = Literal["matern32", "sklearn_ard_matern"]


class Phase(str, enum.Enum):
    """Phases of a run. Transitions (anything else raises ``BOError``)::

        INITIAL -> INFILL -> FINAL -> DONE      (INITIAL -> FINAL when n_infill = 0)
        INITIAL | INFILL | FINAL -> ABORTED
    """

    INITIAL = "initial"
    INFILL = "infill"
    FINAL = "final"
    DONE = "done"
    ABORTED = "aborted"

    def is_finished(self) -> bool:
        return self in (Phase.DONE, Phase.ABORTED)


ALLOWED_TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.INITIAL: frozenset({Phase.INFILL, Phase.FINAL, Phase.ABORTED}),
    Phase.INFILL: frozenset({Phase.FINAL, Phase.ABORTED}),
    Phase.FINAL: frozenset({Phase.DONE, Phase.ABORTED}),
    Phase.DONE: frozenset(),
    Phase.ABORTED: frozenset(),
}


class BOConfig(BaseModel):
    """Settings of one BO run; frozen, JSON-able, so it can live inside a campaign file.

    Defaults are the paper's protocol (10 + 20 + 5, EQI with β = 0.65) with the corrections of
    algorithms.md (Picheny's EQI, maximin LHS, CMA-ES in the unit cube with σ₀ = 0.25).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_init: int = Field(10, ge=2, description="initial design size (seed points included)")
    n_infill: int = Field(20, ge=0, description="EQI infill iterations")
    n_final: int = Field(5, ge=1, description="repeated evaluations of the chosen point")
    beta: float = Field(0.65, gt=0.0, lt=1.0, description="EQI quantile level")
    eqi_variant: Literal["picheny", "mlrmbo"] = "picheny"
    eqi_sd: Literal["noisy", "latent"] = Field(
        "noisy",
        description="sd fed to EQI and q_min: 'noisy' (the GP's predictive sd of a noisy "
        "observation, as algorithms.md pins and mlrMBO passes it) or 'latent' (the kriging sd of "
        "the latent function, s_n in Picheny 2013)",
    )
    infill_criterion: Literal["eqi", "ei"] = Field(
        "eqi",
        description="'eqi' (the paper's Expected Quantile Improvement, default) or 'ei': expected "
        "improvement of the latent function (its sd, whatever eqi_sd says) below EQI's q_min — "
        "not the paper's criterion; see docs/bo.md for what it measured",
    )
    kernel: Kernel = "matern32"
    failure_policy: FailurePolicy = "repropose"
    max_failures: int = Field(10, ge=0, description="abort the run after more failures than this")
    score_min: float = 0.0
    score_max: float = 100.0
    lhs_candidates: int = Field(100, ge=1, description="random LHS designs compared by maximin")
    n_restarts: int = Field(20, ge=1, description="random starts of the GP likelihood (matern32)")
    sklearn_restarts: int = Field(3, ge=0, description="n_restarts_optimizer of the sklearn GP")
    gp_warm_start: bool = Field(True, description="add the previous fit's hyperparameters as a start")
    gp_fit: Literal["ml", "map"] = Field(
        "map",
        description="matern32 hyperparameters: 'map' (default: the multi-start search on likelihood "
        "x the weak log-normal priors below; a deliberate deviation from DiceKriging, see "
        "docs/bo.md) or 'ml' (multi-start maximum likelihood, as DiceKriging / the paper)",
    )
    gp_theta_prior_loc: float = Field(
        3.06, description="MAP: mean of log θ_j, θ in the unit cube (√3·exp(√2 + ½ log 9), Hvarfner et al. 2024)"
    )
    gp_theta_prior_scale: float = Field(3.0, gt=0.0, description="MAP: sd of log θ_j")
    gp_noise_prior_loc: float = Field(
        -3.5, description="MAP: mean of log(τ²/σ²), the noise-to-signal variance ratio (median 0.03)"
    )
    gp_noise_prior_scale: float = Field(1.0, gt=0.0, description="MAP: sd of log(τ²/σ²)")
    gp_ftol: float = Field(
        1e-4,
        gt=0.0,
        lt=1.0,
        description="relative tolerance of the L-BFGS-B refinement of the matern32 likelihood "
        "(scipy's ftol: stop when an iteration gains less than ftol·max(|f|, 1)); scipy's "
        "default 2.2e-9 before state v5",
    )
    gp_theta_upper: float = Field(
        2.0, gt=0.0, description="upper bound of θ_j as a multiple of the design's range (DiceKriging: 2)"
    )
    cma_sigma0: float = Field(0.25, gt=0.0, description="initial CMA-ES step size, unit cube")
    cma_ipop_restarts: int = Field(1, ge=0, description="IPOP restarts per start (population x2)")
    cma_random_starts: int = Field(1, ge=0, description="extra CMA-ES starts: best of a random screen")
    cma_screen_size: int = Field(500, ge=1, description="uniform random points screened for those starts")
    cma_max_generations: int | None = Field(
        None, ge=1, description="generation cap per CMA-ES run; None = 100·d"
    )
    cma_tol_fun: float = Field(5e-2, gt=0.0, description="stop when log-EQI improves less over cma_tol_fun_gens generations; 0.01 before state v3")
    cma_tol_x: float = Field(1e-2, gt=0.0, description="stop when the population sd (unit cube) is below")
    cma_max_resampling: int = Field(
        0, ge=0, description="cmaes n_max_resampling before clipping (0: clip at once; 5 before state v3)"
    )
    cma_snap_bounds: float = Field(
        0.0,
        ge=0.0,
        lt=0.5,
        description="after CMA-ES, greedily move coordinates within this distance (unit cube) of a "
        "bound onto it while the criterion improves; 0 = off",
    )

    cma_tol_fun_gens: int = Field(
        7,
        ge=1,
        description="the generations over which a CMA-ES run's best log-EQI must improve by "
        "cma_tol_fun, else the run stops; 10 before state v5",
    )
    cma_restart_sigma: float | None = Field(
        0.05,
        gt=0.0,
        description="initial step size (unit cube) of an IPOP restart's run, which keeps the last "
        "mean: a local search around where the run ended; None = cma_sigma0, the rule before "
        "state v5",
    )

    cma_restart_only_best: bool = Field(
        True,
        description="give the IPOP restart only to the lane holding the best value (False: every "
        "lane within cma_tol_fun of it, the rule before BO state version 3)",
    )

    @model_validator(mode="after")
    def _check(self) -> BOConfig:
        if not self.score_min < self.score_max:
            raise ValueError(f"score_min {self.score_min} must be below score_max {self.score_max}")
        return self

    @classmethod
    def parse(cls, doc: dict[str, object]) -> BOConfig:
        """Validate a config mapping (e.g. from a campaign file); raises :class:`ConfigError`."""
        from pydantic import ValidationError

        from shared.errors import ConfigError

        try:
            return cls.model_validate(doc)
        except ValidationError as e:
            raise ConfigError(f"invalid BO config: {e}") from e

    @property
    def n_search(self) -> int:
        """Search iterations (initial + infill); final repeats come after."""
        return self.n_init + self.n_infill

    @property
    def n_total(self) -> int:
        return self.n_init + self.n_infill + self.n_final


class Proposal(BaseModel):
    """A point to evaluate: ``params`` in raw units, validated against the run's space."""

    model_config = ConfigDict(frozen=True)

    iteration: int
    phase: Phase
    params: dict[str, float]


class RunResult(BaseModel):
    """Outcome of a finished run: the chosen point and its ``n_final`` scores; mean = result."""

    model_config = ConfigDict(frozen=True)

    best_params: dict[str, float]
    final_scores: list[float]
    final_mean: float
    best_iteration: int = Field(description="search iteration whose point was chosen")
