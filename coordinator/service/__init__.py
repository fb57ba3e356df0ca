"""The coordinator service: queued campaigns, their BO runs, scheduling onto worker slots, resume.

One package, one module per seam (docs/service.md, "Layout"):

- :mod:`~coordinator.service.loop` — :class:`Coordinator`, the service loop: one thread owns
  every piece of state (campaigns, a :class:`~coordinator.runmachine.RunMachine` per run, the
  :class:`~coordinator.scheduler.Scheduler`), drains one inbox and executes the machines'
  commands; submit / cancel / resume of campaigns.
- :mod:`~coordinator.service.setup` — the set-up of a run off the loop (meta-learning: similar
  object(s), bounds, seed points; the BO engine), :class:`MetaLearner`,
  :class:`MemoryMetaLearner`, the developmental memory update.
- :mod:`~coordinator.service.recording` — the record path: results with the run's BO snapshot in
  one transaction per loop step, the runs' rows, and the read side of resume.
- :mod:`~coordinator.service.control` — the control endpoints: Zenoh query -> inbox -> reply,
  status views.
- :mod:`~coordinator.service.objects` — :class:`ObjectResolver` (names, specs, mesh bytes).
- :mod:`~coordinator.service.process` — :class:`CoordinatorService`, the process shell (Zenoh
  session, dispatcher, asset server, hello server, control queryables).

Imports go one way (``tests/farm/test_service_layout.py``): ``process`` -> ``loop`` ->
``setup`` -> ``objects`` and ``loop`` -> ``control`` -> ``recording``; only ``loop`` holds the
loop's state, the others get what they need passed in (``control`` sees the loop through the
narrow :class:`~coordinator.service.control.ControlTarget`). Zenoh
callbacks never touch state: the control queryables only put the query on the inbox; the loop
answers it (a Zenoh query may be replied to from another thread, then dropped).
"""

from coordinator.service.control import ControlItem
from coordinator.service.loop import Coordinator, CoordinatorConfig, DispatcherLike
from coordinator.service.objects import ObjectResolver, remember_objects
from coordinator.service.process import CoordinatorService
from coordinator.service.setup import (
    BOFactory,
    BORestore,
    Bounds,
    MemoryMetaLearner,
    MetaLearner,
    default_bo_factory,
    default_bo_restore,
)

__all__ = [
    "BOFactory",
    "BORestore",
    "Bounds",
    "ControlItem",
    "Coordinator",
    "CoordinatorConfig",
    "CoordinatorService",
    "DispatcherLike",
    "MemoryMetaLearner",
    "MetaLearner",
    "ObjectResolver",
    "default_bo_factory",
    "default_bo_restore",
    "remember_objects",
]
