"""The one exception tree of bofarm.

Every error the project raises on purpose is a :class:`BofarmError`. Each area has its own
subclass so callers can catch by area; backend errors (DuckDB, Zenoh, PyBullet) are translated
once, at the adapter, with ``raise XError(...) from e``. Messages say what is wrong *and* what
to do about it.
"""


class BofarmError(Exception):
    """Root of every error bofarm raises on purpose."""


# --- configuration and input -------------------------------------------------------------
class ConfigError(BofarmError):
    """A configuration or campaign file is invalid."""


class SearchSpaceError(ConfigError):
    """Bad bounds, unknown/missing parameter names, or a point outside the bounds."""


class UnknownObjectError(BofarmError):
    """An object name that neither the catalogue nor the memory knows."""


class UnknownCampaignError(BofarmError):
    """A campaign id (or name) that the memory does not hold."""


# --- Bayesian optimisation ---------------------------------------------------------------
class BOError(BofarmError):
    """Misuse of an optimisation run (ask/tell protocol)."""


class InvalidTellError(BOError):
    """A tell for a point that was never asked, told twice, or with an invalid score."""


class RunFinishedError(BOError):
    """An ask or tell after the run is done or aborted."""


class RunAbortedError(RunFinishedError):
    """The result of a run that was aborted (failure policy, too many failures)."""


# --- simulation / evaluation -------------------------------------------------------------
class EvaluationError(BofarmError):
    """An evaluation could not be carried out."""


class MeshError(EvaluationError):
    """A mesh is empty, broken, non-manifold or absurdly scaled."""


class EvaluationTimeout(EvaluationError):
    """An evaluation ran past its time limit."""


# --- long-term memory --------------------------------------------------------------------
class MemoryStoreError(BofarmError):
    """The DuckDB memory could not be read or written."""


class MemoryLockedError(MemoryStoreError):
    """The memory file is held open by another process (a running coordinator): DuckDB lets no
    other process open it. Read its live copy (docs/schema.md, "Live copy") or ask the coordinator."""


class SchemaVersionError(MemoryStoreError):
    """The memory file has a schema version this code cannot use."""


class ReadOnlyQueryError(MemoryStoreError):
    """A query that is not a single read-only statement."""


class QueryTimeoutError(ReadOnlyQueryError):
    """A read-only query that ran past its time limit and was interrupted."""


# --- meta-learning -----------------------------------------------------------------------
class MetaLearningError(BofarmError):
    """Bounds reduction or similarity could not be computed."""


class InsufficientDataError(MetaLearningError):
    """Too few iterations (or objects) to compute what was asked."""


class SimilarityError(MetaLearningError):
    """A feature could not be computed (no checkpoint, unsamplable mesh, ...)."""


# --- the farm / transport ----------------------------------------------------------------
class FarmError(BofarmError):
    """The coordinator/worker farm failed an operation."""


class ProtocolError(FarmError):
    """A malformed, unknown-kind or wrong-version wire message."""


class VersionSkewError(ProtocolError):
    """The peer speaks another protocol version (``shared.protocol.PROTOCOL_VERSION``): upgrade one side."""


class TransportError(FarmError):
    """Zenoh could not connect, or a request got no reply (possibly denied by access control)."""


class NoReplyError(TransportError):
    """A request got no reply: the peer is not running, or access control denied this identity."""


class InvalidTransitionError(FarmError):
    """An event that the run's state machine cannot accept in its current state (a bug or a
    stale/duplicate message); logged by the service, never silently re-routed."""


# --- reports -----------------------------------------------------------------------------
class ReportError(BofarmError):
    """A report could not be written (output directory, nothing to report, ...)."""
