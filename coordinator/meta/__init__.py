"""Meta-learning: the parameter-bounds reducer (:mod:`coordinator.meta.bounds`, with the DvdM
test in :mod:`coordinator.meta.dvdm`), visual similarity (:mod:`coordinator.meta.similarity`),
transfer BO from similar objects' runs (:mod:`coordinator.meta.transfer`, tested on the synthetic
sibling problems of :mod:`coordinator.meta.siblings`) and the campaign conditions
(:mod:`coordinator.meta.conditions`).

Nothing heavy is imported here: import the submodule you need (similarity loads torch).
"""
