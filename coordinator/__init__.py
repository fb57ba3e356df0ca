"""The coordinator side: BO engine (``coordinator.bo``), meta-learning (``coordinator.meta``),
and the farm service that schedules jobs onto workers over Zenoh.

May import ``shared`` and ``memory``; never imported by ``worker`` or ``memory``.
"""
