# Meta-learning from an object already in the memory (a previous campaign), with the similar
# object pinned instead of found by the similarity module.
name: hammer from memory
objects: [hammer_large]
runs: 5
conditions: [none, bounds]
source: {hammer_large: hammer_small}
seed: 11
