# The paper's experiment (Petit, Dellandréa & Chen, ICDL 2020, Sec. V) with bofarm's catalogue.
#
# 7 target objects, each paired with its similar known sibling (docs/objects.md). The known
# objects are optimised first by this campaign (condition none, default bounds); when all their
# runs are done, the bounds reducer computes each one's reduced bounds from its search
# iterations, and every target is optimised 6 times without (none) and 6 times with (bounds)
# meta-learning. Budget 10 + 20 + 5 evaluations per run, 15 grasp attempts per evaluation.
#
#   farm submit examples/paper.yaml          # then, when it is done:
#   farm report paper --out report/paper --db farm.duckdb
#
# The pairs are pinned (`source`) so that the protocol does not depend on the similarity module;
# delete `source` to let PointNet choose (its choice and distance are recorded with each run).
# 14 known runs + 84 target runs = 98 runs, 3430 evaluations. See docs/reproduce.md.
name: paper
known: [elbow_small, pipe_short, bracket_narrow, hammer_small, bottle_flat, box_small, ring_small]
objects: [elbow_large, pipe_long, bracket_wide, hammer_large, bottle_round, box_large, ring_large]
source:
  elbow_large: elbow_small
  pipe_long: pipe_short
  bracket_wide: bracket_narrow
  hammer_large: hammer_small
  bottle_round: bottle_flat
  box_large: box_small
  ring_large: ring_small
known_runs: 2
runs: 6
conditions: [none, bounds]
sources_first: true
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2020
