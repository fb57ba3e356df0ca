# Run-consensus condition on all 7 pairs of the paper campaign (docs/reproduce.md): the targets
# under `consensus` (each source run reduced alone, hull of the boxes), 6 runs each, on a copy of
# the paper campaign's memory (its known objects' runs are the sources); fresh seed 2023.
#   cp farm.duckdb consensus_full.duckdb
#   farm coordinator --db consensus_full.duckdb --listen tcp/127.0.0.1:7463 &
#   farm worker --connect tcp/127.0.0.1:7463 --slots 2 &
#   farm submit benchmarks/meta_consensus_full.yaml --connect tcp/127.0.0.1:7463
name: meta consensus full
objects: [elbow_large, pipe_long, bracket_wide, hammer_large, bottle_round, box_large, ring_large]
source:
  elbow_large: elbow_small
  pipe_long: pipe_short
  bracket_wide: bracket_narrow
  hammer_large: hammer_small
  bottle_round: bottle_flat
  box_large: box_small
  ring_large: ring_small
runs: 6
conditions: [consensus]
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2023
