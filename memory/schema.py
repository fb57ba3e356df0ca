"""The memory's schema as an ordered list of forward migrations.

A file records every migration applied to it in ``schema_version(version, description,
applied_at)``; its version is the largest one. Opening a file runs the missing migrations in
order, each in its own transaction together with its ``schema_version`` row, so a crash leaves
the file at the previous version. A file of a version above :data:`CURRENT_VERSION` (newer code)
or of a version not in :data:`MIGRATIONS` is refused.

Version 1 is the first, smaller layout (episodic rows without per-attempt outcomes or sim
settings; no semantic or procedural tables). It is kept so that the v1 -> current path is real
code, exercised by the tests; a new file is created by running every migration from v1.
"""

from __future__ import annotations

from dataclasses import dataclass

_P = ", ".join(f"p{i} DOUBLE" for i in range(1, 10))
_PCOLS = ", ".join(f"p{i}" for i in range(1, 10))


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    statements: tuple[str, ...]


_V1 = (
    """CREATE TABLE schema_version (
        version INTEGER PRIMARY KEY,
        description VARCHAR NOT NULL,
        applied_at TIMESTAMP NOT NULL DEFAULT (now()::TIMESTAMP)
    )""",
    """CREATE TABLE campaigns (
        campaign_id VARCHAR PRIMARY KEY,
        name VARCHAR NOT NULL,
        status VARCHAR NOT NULL,
        config JSON,
        created_at TIMESTAMP NOT NULL
    )""",
    """CREATE TABLE runs (
        run_id VARCHAR PRIMARY KEY,
        campaign_id VARCHAR,
        object_name VARCHAR NOT NULL,
        condition VARCHAR NOT NULL,
        seed BIGINT NOT NULL,
        status VARCHAR NOT NULL,
        bo_state JSON,
        updated_at TIMESTAMP NOT NULL
    )""",
    f"""CREATE TABLE episodic (
        campaign_id VARCHAR,
        run_id VARCHAR NOT NULL,
        object_name VARCHAR NOT NULL,
        condition VARCHAR NOT NULL,
        phase VARCHAR NOT NULL CHECK (phase IN ('initial', 'infill', 'final')),
        iteration INTEGER NOT NULL CHECK (iteration >= 0),
        attempt_id INTEGER NOT NULL CHECK (attempt_id >= 0),
        {_P},
        score DOUBLE CHECK (score IS NULL OR (score >= 0 AND score <= 100)),
        seed BIGINT NOT NULL,
        worker_id VARCHAR,
        status VARCHAR NOT NULL,
        failure_reason VARCHAR,
        created_at TIMESTAMP NOT NULL,
        PRIMARY KEY (run_id, iteration, attempt_id)
    )""",
)

_V2 = (
    # campaigns / runs: scheduling priority, bounds used, similarity provenance
    "ALTER TABLE campaigns ADD COLUMN priority INTEGER DEFAULT 0",
    "ALTER TABLE campaigns ADD COLUMN updated_at TIMESTAMP",
    "UPDATE campaigns SET priority = 0, updated_at = created_at",
    "ALTER TABLE runs ADD COLUMN bounds JSON",
    "ALTER TABLE runs ADD COLUMN similar_object VARCHAR",
    "ALTER TABLE runs ADD COLUMN similar_distance DOUBLE",
    "ALTER TABLE runs ADD COLUMN created_at TIMESTAMP",
    "UPDATE runs SET created_at = updated_at",
    # episodic: per-attempt outcomes, sim settings, evaluator, timings
    "ALTER TABLE episodic ADD COLUMN attempt_values DOUBLE[]",
    "ALTER TABLE episodic ADD COLUMN attempt_statuses VARCHAR[]",
    "ALTER TABLE episodic ADD COLUMN attempts JSON",
    "ALTER TABLE episodic ADD COLUMN sim_fingerprint VARCHAR",
    "ALTER TABLE episodic ADD COLUMN sim_settings JSON",
    "ALTER TABLE episodic ADD COLUMN evaluator VARCHAR",
    "ALTER TABLE episodic ADD COLUMN cpu_s DOUBLE",
    "ALTER TABLE episodic ADD COLUMN wall_s DOUBLE",
    # semantic memory
    """CREATE TABLE assets (
        sha256 VARCHAR PRIMARY KEY,
        format VARCHAR NOT NULL,
        size_bytes BIGINT NOT NULL,
        bytes BLOB NOT NULL,
        created_at TIMESTAMP NOT NULL
    )""",
    """CREATE TABLE objects (
        name VARCHAR PRIMARY KEY,
        role VARCHAR NOT NULL,
        family VARCHAR,
        sibling VARCHAR,
        mass_kg DOUBLE NOT NULL,
        friction DOUBLE NOT NULL,
        mesh_sha256 VARCHAR NOT NULL,
        mesh_format VARCHAR NOT NULL,
        mesh_path VARCHAR,
        decomposition_sha256 VARCHAR,
        extents DOUBLE[],
        point_cloud FLOAT[][],
        created_at TIMESTAMP NOT NULL
    )""",
    """CREATE TABLE object_features (
        object_name VARCHAR NOT NULL,
        descriptor VARCHAR NOT NULL,
        model_version VARCHAR NOT NULL,
        dim INTEGER NOT NULL,
        feature FLOAT[] NOT NULL,
        created_at TIMESTAMP NOT NULL,
        PRIMARY KEY (object_name, descriptor)
    )""",
    # procedural memory
    f"""CREATE TABLE run_results (
        run_id VARCHAR PRIMARY KEY,
        campaign_id VARCHAR,
        object_name VARCHAR NOT NULL,
        condition VARCHAR NOT NULL,
        {_P},
        final_scores DOUBLE[] NOT NULL,
        final_mean DOUBLE NOT NULL,
        n_search INTEGER NOT NULL,
        created_at TIMESTAMP NOT NULL
    )""",
    "CREATE SEQUENCE reduced_bounds_id START 1",
    """CREATE TABLE reduced_bounds (
        bounds_id INTEGER PRIMARY KEY DEFAULT nextval('reduced_bounds_id'),
        object_name VARCHAR NOT NULL,
        method VARCHAR NOT NULL,
        bounds JSON NOT NULL,
        source_bounds JSON NOT NULL,
        source_runs VARCHAR[] NOT NULL,
        n_total INTEGER NOT NULL,
        n_best INTEGER NOT NULL,
        provenance JSON NOT NULL,
        code_version VARCHAR NOT NULL,
        created_at TIMESTAMP NOT NULL
    )""",
    # views for the common questions
    """CREATE VIEW search_iterations AS
        SELECT * FROM episodic
        WHERE phase IN ('initial', 'infill') AND status = 'ok' AND score IS NOT NULL""",
    """CREATE VIEW learning_curve AS
        SELECT run_id, campaign_id, object_name, condition, iteration, attempt_id, phase, score,
               max(score) OVER (PARTITION BY run_id ORDER BY iteration, attempt_id
                                ROWS BETWEEN UNBOUNDED PRECEDING AND CURRENT ROW) AS best_so_far,
               created_at
        FROM search_iterations""",
    f"""CREATE VIEW final_scores AS
        SELECT campaign_id, condition, object_name, run_id,
               count(*) AS n_final,
               avg(score) AS final_mean,
               list(score ORDER BY iteration, attempt_id) AS scores,
               {", ".join(f"any_value(p{i}) AS p{i}" for i in range(1, 10))}
        FROM episodic
        WHERE phase = 'final' AND status = 'ok' AND score IS NOT NULL
        GROUP BY campaign_id, condition, object_name, run_id""",
    """CREATE VIEW final_scores_by_condition AS
        SELECT campaign_id, condition, count(*) AS n_runs,
               avg(final_mean) AS mean, stddev_samp(final_mean) AS sd,
               min(final_mean) AS min, median(final_mean) AS median, max(final_mean) AS max
        FROM final_scores
        GROUP BY campaign_id, condition""",
    f"""CREATE VIEW best_params AS
        SELECT object_name, run_id, campaign_id, condition, final_mean, n_final, {_PCOLS}
        FROM final_scores
        QUALIFY row_number() OVER (PARTITION BY object_name ORDER BY final_mean DESC, run_id) = 1""",
    """CREATE VIEW latest_bounds AS
        SELECT * FROM reduced_bounds
        QUALIFY row_number() OVER (PARTITION BY object_name, method
                                   ORDER BY created_at DESC, bounds_id DESC) = 1""",
    """CREATE VIEW run_progress AS
        SELECT r.run_id, r.campaign_id, r.object_name, r.condition, r.status,
               count(e.run_id) AS n_evaluations,
               count(e.score) AS n_scored,
               max(e.score) FILTER (WHERE e.phase IN ('initial', 'infill')) AS best_search_score,
               r.updated_at
        FROM runs r LEFT JOIN episodic e USING (run_id)
        GROUP BY ALL""",
)

_V3 = (
    # the meta-learning set-up of a run (coordinator.meta.conditions.MetaSetup.to_json)
    "ALTER TABLE runs ADD COLUMN setup JSON",
)

_V4 = (
    # why a run ended the way it did (an aborted run's reason: set-up failed, poisoned job, ...)
    "ALTER TABLE runs ADD COLUMN status_reason VARCHAR",
)

MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "initial layout: campaigns, runs, episodic", _V1),
    Migration(2, "attempt outcomes, sim settings, semantic + procedural memory, views", _V2),
    Migration(3, "runs.setup: the meta-learning set-up of a run (similar objects, bounds, seed points)", _V3),
    Migration(4, "runs.status_reason: why a run was aborted", _V4),
)

CURRENT_VERSION: int = MIGRATIONS[-1].version

#: Tables and views of the current schema (what ``farm export`` accepts).
TABLES = ("schema_version", "campaigns", "runs", "episodic", "assets", "objects",
          "object_features", "run_results", "reduced_bounds")
VIEWS = ("search_iterations", "learning_curve", "final_scores", "final_scores_by_condition",
         "best_params", "latest_bounds", "run_progress")
