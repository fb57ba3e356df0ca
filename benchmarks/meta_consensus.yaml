# Run-consensus experiment (docs/reproduce.md): targets of the paper campaign under condition
# `bounds` with their source's run-consensus box (hull of the per-run reduced boxes) instead of
# the pooled one. Run it on the copy made by benchmarks/meta_consensus_setup.py (which stores
# the consensus boxes as the sources' latest rows); fresh seed 2022.
name: meta consensus
objects: [ring_large, bottle_round, elbow_large]
source:
  ring_large: ring_small
  bottle_round: bottle_flat
  elbow_large: elbow_small
runs: 3
conditions: [bounds]
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2022
