# The paper campaign's targets under the `transfer` condition (eager: the sources' best points
# and box points in the initial design, the trust-gated box; docs/transfer.md), learning from the
# known objects' finished runs already in the memory: submit it to the coordinator whose memory
# holds a finished `examples/paper.yaml` campaign (same simulator settings), after that one.
# Its runs compare with that campaign's `none` runs (docs/reproduce.md, "Transfer on version 5").
#
#   farm submit examples/paper_transfer.yaml
name: paper transfer eager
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
conditions: [transfer]
meta: {transfer: eager}
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2020
