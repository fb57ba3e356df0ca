# Targeted experiment of docs/reproduce.md ("Where and why they differ"): do better-informed
# sources (6 known runs instead of 2) give reduced bounds that contain the target's good region,
# and do the worst pairs of the paper campaign (bracket, ring) then gain?
# Fresh seed (2021), so none of these runs repeats a run of the paper campaign (seed 2020).
#   farm coordinator --db /tmp/meta2/exp/sources6.duckdb --listen tcp/127.0.0.1:7461 &
#   nice -n 10 farm worker --connect tcp/127.0.0.1:7461 --slots 1 &
#   farm submit benchmarks/meta_sources6.yaml --connect tcp/127.0.0.1:7461
name: meta sources6
known: [elbow_small, bracket_narrow, ring_small]
objects: [bracket_wide, ring_large]
source:
  bracket_wide: bracket_narrow
  ring_large: ring_small
known_runs: 6
runs: 3
conditions: [bounds]
sources_first: true
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2021
