"""Campaign files: what a user queues with ``farm submit`` (YAML or TOML), validated with pydantic.

A campaign optimises target objects under one or more conditions, ``runs`` times each:

- ``none``: plain BO in the default bounds;
- ``bounds``: BO in the reduced bounds of the most similar known object (Petit et al. 2020);
- ``seed``: BO in the default bounds whose initial design is seeded with the best parameters of
  the most similar known object (transfer learning, Petit 2018);
- ``bounds+seed``: both: the reduced bounds, and the similar object's best parameters that lie
  inside them in the initial design;
- ``box``: BO in the bounding box of the best points of the ``meta.k`` most similar known
  objects (Perrone et al. 2019);
- ``extend``: the reduced bounds with bound extension (a side the best points pile against is
  widened, never past the default bounds, which are the simulator's hard limits);
- ``consensus``: the hull of the reduced boxes of each of the source's runs reduced alone (a
  parameter is cut only as far as every source run supports; beyond the paper);
- ``transfer``: BO in the default bounds with a ranking-weighted ensemble of the ``meta.k`` most
  similar known objects' runs and the target's own GP, each source trusted as far as the
  target's own evaluations confirm it, seeds and a trust-gated box from the sources
  (``coordinator.meta.transfer.TransferRun``; plain BO when no source is confirmed).

The "most similar known object" is found by the similarity module among the objects that have
completed runs in the memory, unless the campaign pins it (``source: {target: known}``). Known
objects listed under ``known`` are optimised by the campaign itself (condition ``none``); with
``sources_first: true`` the target runs wait until every known run is done.

:func:`parse_campaign` turns text into a :class:`Campaign` and raises :class:`ConfigError` whose
message names each offending field (``budget.n_init: ...``, ``objects[1]: unknown object 'foo'
(known: ...)``). :func:`expand_runs` turns a campaign into its :class:`RunSpec` list (pure).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Collection
from enum import Enum
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from shared.errors import ConfigError, UnknownObjectError
from shared.evaluation import SimSettings
from shared.objects import NAME_PATTERN, NAME_RULE


class Condition(str, Enum):
    """How a run uses the long-term memory."""

    NONE = "none"
    BOUNDS = "bounds"
    SEED = "seed"
    BOUNDS_SEED = "bounds+seed"
    BOX = "box"
    EXTEND = "extend"
    CONSENSUS = "consensus"
    TRANSFER = "transfer"

    @property
    def needs_source(self) -> bool:
        """The condition uses a similar known object from the memory."""
        return self is not Condition.NONE

    @property
    def reduces_bounds(self) -> bool:
        """The run searches in the similar object's reduced bounds (paper, extension or run
        consensus)."""
        return self in (Condition.BOUNDS, Condition.BOUNDS_SEED, Condition.EXTEND, Condition.CONSENSUS)

    @property
    def seeds_design(self) -> bool:
        """The similar object's best parameters go into the initial design."""
        return self in (Condition.SEED, Condition.BOUNDS_SEED)

    @property
    def transfers(self) -> bool:
        """The run is a :class:`coordinator.meta.transfer.TransferRun` over the similar objects' runs."""
        return self is Condition.TRANSFER


class MetaSettings(BaseModel):
    """Knobs of the meta-learning conditions (``meta:`` in a campaign file)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    k: int = Field(3, ge=1, le=100, description="box / transfer: how many most similar known objects it uses")
    box_margin: float = Field(0.0, ge=0, le=0.5, description="box: margin added on each side, x the default width")
    n_seed: int | None = Field(None, ge=1, le=1000, description="seed: seed points (default n_init // 2, at least 1)")
    transfer: Literal["default", "eager"] = Field(
        "default", description="transfer: 'default' (the trust-weighted ensemble alone) or 'eager' (also "
        "the sources' best points and box points in the initial design and the trust-gated box; "
        "docs/transfer.md measures both)")


class Budget(BaseModel):
    """Evaluations of one run: initial design, infill iterations, final repeats of the best point."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_init: int = Field(10, ge=2, le=1000)
    n_infill: int = Field(20, ge=0, le=10_000)
    n_final: int = Field(5, ge=1, le=1000)

    @property
    def total(self) -> int:
        return self.n_init + self.n_infill + self.n_final


_NAME = re.compile(NAME_PATTERN)

# --- limits (issue 17, findings 5 and 6; docs/campaigns.md "Limits") ------------------------------
#: most runs one campaign may expand to
MAX_RUNS = 10_000
#: most evaluations one campaign may plan (runs x budget.total)
MAX_EVALUATIONS = 1_000_000
#: most objects in ``objects`` and in ``known``
MAX_OBJECTS = 100
#: largest campaign file (bytes), read before parsing; the same as a control request's limit
MAX_CAMPAIGN_BYTES = 1 << 20
#: every number in a campaign file is finite and at most this large in magnitude
MAX_NUMBER = 1e10


class Campaign(BaseModel):
    """A campaign file, validated. Field docs are the user documentation (docs/campaigns.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9_.\- ]{1,80}$", description="a label for humans")
    objects: list[str] = Field(min_length=1, max_length=MAX_OBJECTS, description="target objects to optimise")
    known: list[str] = Field(default_factory=list, max_length=MAX_OBJECTS,
                             description="known objects this campaign optimises itself")
    runs: int = Field(1, ge=1, le=1000, description="runs per target object and condition")
    known_runs: int | None = Field(None, ge=1, le=1000, description="runs per known object (default: runs)")
    conditions: list[Condition] = Field(default_factory=lambda: [Condition.NONE], min_length=1)
    source: dict[str, str] = Field(default_factory=dict, description="pinned similar object per target")
    sources_first: bool = Field(False, description="targets wait until every known run is done")
    budget: Budget = Budget()
    attempts: int = Field(15, ge=1, le=1000, description="grasp attempts per evaluation")
    sim: SimSettings = SimSettings()
    seed: int = Field(0, ge=0, lt=2**32, description="campaign seed: every run and evaluation seed derives from it")
    priority: int = Field(0, ge=-1000, le=1000, description="higher runs first")
    batch_size: int = Field(1, ge=1, le=64, description="infill points asked at once per run (q)")
    bo: dict[str, Any] = Field(default_factory=dict, description="BOConfig overrides (coordinator.bo.BOConfig)")
    meta: MetaSettings = MetaSettings()

    @field_validator("objects", "known")
    @classmethod
    def _names(cls, v: list[str]) -> list[str]:
        for i, name in enumerate(v):
            if not _NAME.match(name):
                raise ValueError(f"[{i}] {name[:80]!r} is not an object name ({NAME_RULE})")
        dup = sorted({n for n in v if v.count(n) > 1})
        if dup:
            raise ValueError(f"objects listed twice: {dup}")
        return v

    @field_validator("conditions")
    @classmethod
    def _unique_conditions(cls, v: list[Condition]) -> list[Condition]:
        dup = sorted({c.value for c in v if v.count(c) > 1})
        if dup:
            raise ValueError(f"conditions listed twice: {dup}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Campaign:
        both = sorted(set(self.objects) & set(self.known))
        if both:
            raise ValueError(f"objects {both} are listed both as targets (objects) and as known")
        for tgt, src in self.source.items():
            if tgt not in self.objects:
                raise ValueError(f"source: {tgt!r} is not one of the target objects {self.objects}")
            if src == tgt:
                raise ValueError(f"source.{tgt}: an object cannot be its own source")
        if "attempts" in self.sim.model_fields_set and self.sim.attempts != self.attempts:
            raise ValueError(
                f"sim.attempts ({self.sim.attempts}) conflicts with attempts ({self.attempts}): set only `attempts`"
            )
        if self.meta.n_seed is not None and self.meta.n_seed > self.budget.n_init:
            raise ValueError(
                f"meta.n_seed ({self.meta.n_seed}) is larger than the initial design (budget.n_init = {self.budget.n_init})"
            )
        if self.sources_first and not self.known:
            raise ValueError("sources_first: true needs a `known` list of objects to optimise first")
        n_runs = self.n_runs
        if n_runs > MAX_RUNS:
            raise ValueError(
                f"the campaign expands to {n_runs} runs, more than the {MAX_RUNS} a campaign may have "
                "(known x known_runs + objects x conditions x runs); split it into several campaigns")
        n_evals = n_runs * self.budget.total
        if n_evals > MAX_EVALUATIONS:
            raise ValueError(
                f"the campaign plans {n_evals} evaluations ({n_runs} runs x {self.budget.total}), more "
                f"than the {MAX_EVALUATIONS} a campaign may plan; fewer runs or a smaller budget")
        return self

    @property
    def n_runs(self) -> int:
        """How many runs :func:`expand_runs` makes of this campaign."""
        return len(self.known) * (self.known_runs or self.runs) + len(self.objects) * len(self.conditions) * self.runs

    # -- derived --------------------------------------------------------------------------
    @property
    def settings(self) -> SimSettings:
        """The simulator settings of every evaluation (``attempts`` applied)."""
        return self.sim.model_copy(update={"attempts": self.attempts})

    def object_names(self) -> list[str]:
        return list(self.known) + list(self.objects) + [s for s in self.source.values() if s not in self.known]


class RunSpec(BaseModel):
    """One BO run of a campaign: constant problem data (mlrMBO's OptProblem)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    run_id: str
    campaign_id: str
    run_index: int = Field(ge=0)
    object_name: str
    role: Literal["known", "target"]
    condition: Condition
    #: pinned similar object for a meta-learning condition (None = ask the similarity module)
    source: str | None = None
    #: the run waits until every known run of its campaign is done
    wait_for_sources: bool = False
    budget: Budget
    batch_size: int
    settings: SimSettings
    campaign_seed: int
    priority: int
    bo: dict[str, Any] = Field(default_factory=dict)
    meta: MetaSettings = MetaSettings()

    @property
    def n_seed(self) -> int:
        """How many seed points a ``seed``/``bounds+seed`` run asks for."""
        return self.meta.n_seed if self.meta.n_seed is not None else max(1, self.budget.n_init // 2)

    @property
    def bo_seed(self) -> int:
        """Seed of the run's BO engine: from (campaign seed, run index), never from time."""
        return derive_seed(self.campaign_seed, self.run_index, -1)

    def eval_seed(self, iteration: int, redo: int = 0) -> int:
        """Simulator seed of one evaluation: from (campaign seed, run index, iteration) only, so a
        redone job (new dispatch attempt) gets the same score. ``redo`` > 0 numbers the
        re-proposals of an iteration whose evaluation failed (the BO failure policy
        ``repropose``): each gets its own seed, still independent of timing."""
        if redo:
            return derive_seed(self.campaign_seed, self.run_index, iteration, redo)
        return derive_seed(self.campaign_seed, self.run_index, iteration)


def derive_seed(campaign_seed: int, run_index: int, iteration: int, redo: int = 0) -> int:
    """A 31-bit seed from ``(campaign_seed, run_index, iteration[, redo])`` via numpy's SeedSequence."""
    words = [int(campaign_seed), int(run_index), int(iteration) + 1] + ([int(redo)] if redo else [])
    return int(np.random.SeedSequence(words).generate_state(1, dtype=np.uint32)[0] >> 1)


def expand_runs(campaign: Campaign, campaign_id: str) -> list[RunSpec]:
    """The campaign's runs in a fixed order: known objects first, then target x condition x k.

    Run ``i`` gets ``run_id = f"{campaign_id}/r{i:03d}"``; its seeds derive from its index.
    """
    specs: list[RunSpec] = []
    common = dict(
        campaign_id=campaign_id,
        budget=campaign.budget,
        batch_size=campaign.batch_size,
        settings=campaign.settings,
        campaign_seed=campaign.seed,
        priority=campaign.priority,
        bo=dict(campaign.bo),
        meta=campaign.meta,
    )

    def add(obj: str, role: Literal["known", "target"], cond: Condition, source: str | None, wait: bool) -> None:
        i = len(specs)
        specs.append(
            RunSpec(
                run_id=f"{campaign_id}/r{i:03d}",
                run_index=i,
                object_name=obj,
                role=role,
                condition=cond,
                source=source,
                wait_for_sources=wait,
                **common,  # type: ignore[arg-type]
            )
        )

    for obj in campaign.known:
        for _ in range(campaign.known_runs or campaign.runs):
            add(obj, "known", Condition.NONE, None, False)
    for obj in campaign.objects:
        for cond in campaign.conditions:
            for _ in range(campaign.runs):
                src = campaign.source.get(obj) if cond.needs_source else None
                add(obj, "target", cond, src, campaign.sources_first)
    return specs


# --- parsing ---------------------------------------------------------------------------------
def parse_campaign(
    text: str,
    fmt: Literal["yaml", "toml"] = "yaml",
    *,
    known_objects: Collection[str] | None = None,
    where: str = "campaign",
) -> Campaign:
    """Parse and validate a campaign from YAML or TOML text.

    ``known_objects``: the object names the coordinator can simulate (catalogue + memory); when
    given, every object name is checked against it. Raises :class:`ConfigError` whose message
    lists every offending field, e.g. ``objects[1]: unknown object 'foo' (known: a, b)``.
    """
    if len(text) > MAX_CAMPAIGN_BYTES:
        raise ConfigError(f"{where}: {len(text)} characters is larger than a campaign may be ({MAX_CAMPAIGN_BYTES})")
    try:
        data = tomllib.loads(text) if fmt == "toml" else yaml.safe_load(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as e:
        msg = str(e)
        msg = msg if len(msg) <= 600 else msg[:600] + " ..."
        raise ConfigError(f"{where}: not valid {fmt.upper()}: {msg}") from None
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to be a campaign") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of campaign fields at the top level, got {type(data).__name__}")
    bad = _bad_numbers(data)
    if bad:
        raise ConfigError(f"{where}: invalid campaign:\n" + "\n".join(
            f"  {loc}: {v!r} is not a finite number of magnitude at most {MAX_NUMBER:g}" for loc, v in bad[:10]))
    try:
        campaign = Campaign.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"{where}: invalid campaign:\n" + format_validation_error(e)) from e
    if known_objects is not None:
        check_objects(campaign, known_objects, where=where)
    return campaign


#: most values (mappings, lists, scalars) a campaign document may hold; a YAML alias counts each
#: time it is used, so an alias bomb ("billion laughs") is refused before it is walked
MAX_NODES = 100_000


def _bad_numbers(doc: Any) -> list[tuple[str, Any]]:
    """``(field path, value)`` of every number that is not finite or larger than
    :data:`MAX_NUMBER`; :class:`ConfigError` past :data:`MAX_NODES` values."""
    bad: list[tuple[str, Any]] = []
    stack: list[tuple[Any, str]] = [(doc, "")]
    n = 0
    while stack:
        node, loc = stack.pop()
        n += 1
        if n > MAX_NODES:
            raise ConfigError(f"the campaign holds more than {MAX_NODES} values (YAML aliases count each use); "
                              "it cannot be a real campaign")
        if isinstance(node, bool):
            continue
        if isinstance(node, int | float):
            try:
                ok = abs(float(node)) <= MAX_NUMBER  # False for NaN and infinities
            except OverflowError:  # an int too large for a float
                ok = False
            if not ok:
                bad.append((loc or "<top level>", node if isinstance(node, float) else f"{str(node)[:20]}..."))
        elif isinstance(node, dict):
            stack.extend((v, f"{loc}.{k}" if loc else str(k)) for k, v in reversed(list(node.items())))
        elif isinstance(node, list):
            stack.extend((v, f"{loc}[{i}]") for i, v in reversed(list(enumerate(node))))
    return bad


def read_campaign_text(path: str | Path) -> str:
    """The text of a campaign file, refused **before reading** when larger than
    :data:`MAX_CAMPAIGN_BYTES` (``farm submit`` and ``--check``)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_CAMPAIGN_BYTES:
            raise ConfigError(
                f"{p}: {size} bytes is larger than a campaign file may be ({MAX_CAMPAIGN_BYTES} bytes)")
        with p.open("rb") as f:
            raw = f.read(MAX_CAMPAIGN_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"cannot read campaign file {p}: {e.strerror or e}") from e
    if len(raw) > MAX_CAMPAIGN_BYTES:  # grew since the stat (or a pipe)
        raise ConfigError(f"{p}: larger than a campaign file may be ({MAX_CAMPAIGN_BYTES} bytes)")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{p}: not UTF-8 text ({e.reason} at byte {e.start}); is it a campaign file?") from None


def load_campaign(path: str | Path, *, known_objects: Collection[str] | None = None) -> Campaign:
    """Read a campaign file (``.yaml``/``.yml``/``.toml``); see :func:`parse_campaign`."""
    p = Path(path)
    return parse_campaign(read_campaign_text(p), format_of(p), known_objects=known_objects, where=str(p))


def format_of(path: str | Path) -> Literal["yaml", "toml"]:
    """``toml`` for a ``.toml`` file, else ``yaml``."""
    return "toml" if str(path).lower().endswith(".toml") else "yaml"


def check_objects(campaign: Campaign, known_objects: Collection[str], *, where: str = "campaign") -> None:
    """Raise :class:`UnknownObjectError` listing every object name that is not in ``known_objects``."""
    known = set(known_objects)
    shown = ", ".join(sorted(known)[:30]) + (", ..." if len(known) > 30 else "")
    errors = []
    for field in ("known", "objects"):
        for i, name in enumerate(getattr(campaign, field)):
            if name not in known:
                errors.append(f"  {field}[{i}]: unknown object {name!r} (known: {shown})")
    for tgt, src in campaign.source.items():
        if src not in known:
            errors.append(f"  source.{tgt}: unknown object {src!r} (known: {shown})")
    if errors:
        raise UnknownObjectError(f"{where}: invalid campaign:\n" + "\n".join(errors))


def check_bo(campaign: Campaign, where: str = "campaign") -> None:
    """Validate the campaign's ``bo`` overrides against the real ``coordinator.bo.BOConfig``
    (raises :class:`ConfigError` naming the field, e.g. ``bo.beta: ...``)."""
    from coordinator.bo import BOConfig

    clash = sorted(set(campaign.bo) & {"n_init", "n_infill", "n_final"})
    if clash:
        raise ConfigError(f"{where}: invalid campaign:\n  bo.{clash[0]}: set the budget under `budget`, not `bo`")
    try:
        BOConfig(**{**campaign.bo, **campaign.budget.model_dump()})
    except ValidationError as e:
        lines = format_validation_error(e).splitlines()
        raise ConfigError(f"{where}: invalid campaign:\n" + "\n".join(ln.replace("  ", "  bo.", 1) for ln in lines)) from e
    except TypeError as e:
        raise ConfigError(f"{where}: invalid campaign:\n  bo: {e}") from e


def stored_form(campaign: Campaign) -> dict[str, Any]:
    """The campaign as the coordinator stores it: the fields the file set, plus every simulator
    setting and every BO setting (defaults resolved, the budget excepted) pinned explicitly, so
    that a coordinator of a later version resuming it keeps the settings its first evaluations
    ran with instead of switching to new defaults halfway (scores of different settings never
    mix). Read back with :func:`from_stored_form`."""
    from coordinator.bo import BOConfig

    doc = campaign.model_dump(mode="json", exclude_unset=True)
    doc["sim"] = campaign.sim.model_dump(mode="json", exclude={"attempts"})
    budget = set(campaign.budget.model_dump())
    full = BOConfig(**{**campaign.bo, **campaign.budget.model_dump()}).model_dump(mode="json")
    doc["bo"] = {k: v for k, v in full.items() if k not in budget}
    return doc


def from_stored_form(doc: dict[str, Any]) -> Campaign:
    """A stored campaign (:func:`stored_form`). Simulator settings missing from it were stored
    before they existed and take their old values (``SimSettings.from_stored``); a campaign
    stored before BO settings were pinned runs its unstarted runs with today's BO defaults."""
    doc = dict(doc)
    sim = dict(doc.get("sim", {}))
    doc["sim"] = SimSettings.from_stored(sim).model_dump(mode="json", exclude=set() if "attempts" in sim else {"attempts"})
    return Campaign.model_validate(doc)


def format_validation_error(e: ValidationError) -> str:
    """One line per error: ``  budget.n_init: Input should be greater than or equal to 2 (got 1)``."""
    lines = []
    for err in e.errors():
        loc = ""
        for part in err["loc"]:
            loc += f"[{part}]" if isinstance(part, int) else (f".{part}" if loc else str(part))
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        extra = ""
        if err["type"] not in ("missing", "model_type") and not isinstance(got, dict | list):
            r = repr(got)
            extra = f" (got {r[:80]}{'...' if len(r) > 80 else ''})"
        lines.append(f"  {loc or '<top level>'}: {msg}{extra}")
    return "\n".join(lines)
