# Learn the large elbow with meta-learning from the small one (Petit et al. 2020).
# The known object is optimised first (sources_first); then the target runs under three
# conditions: plain BO, BO in the known object's reduced bounds, BO seeded with its best points.
name: elbow transfer
known: [elbow_small]
objects: [elbow_large]
known_runs: 3            # runs of the known object (default: runs)
runs: 3                  # runs per target object and condition
conditions: [none, bounds, seed]
sources_first: true      # target runs wait until every known run is done
budget: {n_init: 10, n_infill: 20, n_final: 5}   # the paper's protocol
attempts: 15             # grasp attempts per evaluation
sim:
  n_instances: 10        # objects in the heap
  time_limit_s: 300
seed: 7
priority: 0
