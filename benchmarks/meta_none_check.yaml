# Seed-to-seed check (docs/reproduce.md): condition none again, fresh seed, for the two targets
# whose meta-learning results disagree between campaigns.
name: none check
objects: [bracket_wide, ring_large]
runs: 6
conditions: [none]
budget: {n_init: 10, n_infill: 20, n_final: 5}
attempts: 15
seed: 2024
