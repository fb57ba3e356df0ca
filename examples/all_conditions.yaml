name: all conditions
known: [elbow_small, pipe_short, box_small]
objects: [elbow_large]
known_runs: 2
runs: 3
conditions: [none, bounds, seed, bounds+seed, box, extend]
sources_first: true
meta: {k: 2, n_seed: 3}
budget: {n_init: 10, n_infill: 20, n_final: 5}
seed: 17
