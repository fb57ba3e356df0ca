"""Meta-learning: the parameter-bounds reducer (:mod:`coordinator.meta.bounds`, with the DvdM
test in :mod:`coordinator.meta.dvdm`) and visual similarity (:mod:`coordinator.meta.similarity`).

Nothing heavy is imported here: import the submodule you need (similarity loads torch).
"""
