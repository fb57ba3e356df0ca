"""Simulator version 3's grasp hold: friction-limited, decided by the forces the physics computed.

A parallel-jaw friction grasp holds while the load that friction must carry stays inside the
pads' **limit surface** (Goyal, Ruina & Papadopoulos 1991; the "soft finger" contact model of
grasp analysis): a tangential force up to ``mu * N`` and a torsional moment about the closing
axis up to ``mu * N * TORSION_ARM_M``, combined elliptically, ``N`` being the pads' total normal
force. Bullet's own friction between velocity-controlled fingers and a convex hull does not obey
that robustly (it creeps, and the verdict moves with the time step and the solver iterations),
so version 3 splits the job:

1. the **normal forces are Bullet's**: the fingers close under a motor force limit (p2) and
   squeeze the object; :class:`SqueezeMeter` reads every finger-object contact point's normal
   force, position and normal for the last steps of the squeeze: the pads' contact normals and
   centroids, and the squeeze along the closing axis (the net squeeze force and moment,
   non-zero on a cone or a wedge, are kept: they push it out of the fingers);
2. the object is then held by a rigid constraint to the palm at the grasp point (the pads'
   contact centroid) with finger-object collisions off, and at every step the **constraint force
   the solver needed** (gravity, lift and transport accelerations, neighbours dragged along, a
   hooked ring) minus the squeeze's own push is the load friction must carry;
3. :func:`load_ratio` compares that load with the limit surface; above 1 for ``SLIP_TIME_S`` of
   simulated time, the grasp slips: the constraint goes and the object falls out of the fingers.

Nothing in the hold/slip decision looks at the parameters: it is the solver's constraint force
against the solver's contact normal forces (``tests/worker/sim/test_hold.py`` checks it against
the Coulomb prediction ``2 mu F >= m (g + a)`` on a grid, under several time steps and solver
iteration counts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: effective lever arm of the pads' torsional friction (m): a uniform circular contact patch of
#: radius r resists (2/3) mu N r about its normal, a square one of side a about 0.38 mu N a: 8 mm stands
#: for the 20 mm pads
TORSION_ARM_M = 0.008
#: the load must exceed the limit surface this long (simulated s) for the grasp to slip: one
#: step's impact spike does not drop an object, a sustained overload does, at any time step
SLIP_TIME_S = 0.02


@dataclass(frozen=True)
class Squeeze:
    """The fingers' grip on one object, averaged over the end of the squeeze (world frame, SI).

    ``pad_normal_n``: each finger's total normal force on the object; ``point``: the grasp point
    (midway between the two pads' force-weighted contact centroids); ``net_force`` /
    ``net_moment``: the squeeze's resultant on the object (about ``point``), zero for a
    symmetric grasp of a box, an upward push on a cone gripped above its widest section.
    """

    pad_normal_n: tuple[float, float]
    point: np.ndarray  # (3,)
    net_force: np.ndarray  # (3,)
    net_moment: np.ndarray  # (3,)

    @property
    def normal_n(self) -> float:
        return self.pad_normal_n[0] + self.pad_normal_n[1]


class SqueezeMeter:
    """Accumulates the contact points of both fingers with one object over several steps.

    ``add_step((pad0_points, pad1_points))`` once per step (``points``: PyBullet
    ``getContactPoints`` rows with the gripper as body A and the object as body B);
    :meth:`squeeze` turns them into the grip the object keeps once it is lifted.
    """

    def __init__(self) -> None:
        self.steps = 0
        self._n = [0.0, 0.0]  # per pad: sum of normal forces
        self._np = [np.zeros(3), np.zeros(3)]  # per pad: sum of N * contact position
        self._nn = [np.zeros(3), np.zeros(3)]  # per pad: sum of N * normal (into the object)

    def add_step(self, pad_points: tuple[list, list]) -> None:
        self.steps += 1
        for pad, points in enumerate(pad_points):
            for cp in points:
                n = float(cp[9])
                if n <= 0.0:
                    continue
                # contactNormalOnB points from the object (B) to the finger (A): the finger
                # pushes the object along its negative
                self._n[pad] += n
                self._np[pad] += n * np.asarray(cp[6], float)
                self._nn[pad] -= n * np.asarray(cp[7], float)

    def squeeze(self, axis, centre) -> Squeeze | None:
        """The grip on the lifted object, or None when a finger never pushed on it.

        ``axis``: the closing axis (unit, world); ``centre``: a point on the fingers' centre
        line (world; midway between the pads, across the closing axis in their middle). Each
        pad's contact normal is the force-weighted average of its contact points. A face-on-face
        contact is a handful of points that Bullet's solver loads unevenly (one corner may carry
        it all), so the grasp point is not their centroid but where the pads press: on the
        fingers' centre line, at the contacts' mean height and midway between the two pads'
        contacts along the closing axis. While the object still rests on the heap the two pads'
        pushes differ (the heap takes the difference); lifted, the same motors push it
        equally, so each pad's push along the closing axis is the mean of the two measured ones,
        and its normal force that push over the pad normal's share of the axis.
        """
        if self.steps == 0 or min(self._n) <= 0.0:
            return None
        u = np.asarray(axis, float)
        o = np.asarray(centre, float)
        raw = [self._np[i] / self._n[i] for i in (0, 1)]
        # each pad presses on the centre line at its contacts' height and distance along the axis
        centroids = [o + float((c - o) @ u) * u + np.array([0.0, 0.0, c[2] - o[2]]) for c in raw]
        normals = [self._nn[i] / np.linalg.norm(self._nn[i]) for i in (0, 1)]
        along = [abs(float(normals[i] @ u)) for i in (0, 1)]
        if min(along) < 0.1:  # a pad pushing (nearly) across the closing axis squeezes nothing
            return None
        push = 0.5 * sum(self._nn[i] @ u * (1.0 if i == 0 else -1.0) for i in (0, 1)) / self.steps
        push = abs(float(push))
        pads = [push / along[i] for i in (0, 1)]
        point = 0.5 * (centroids[0] + centroids[1])
        force = pads[0] * normals[0] + pads[1] * normals[1]
        moment = sum(np.cross(centroids[i] - point, pads[i] * normals[i]) for i in (0, 1))
        return Squeeze((pads[0], pads[1]), point, force, moment)


def load_ratio(force_on_object, moment_on_object, squeeze: Squeeze, mu: float, axis) -> float:
    """Where the friction load lies on the pads' limit surface: below 1 the grasp holds.

    ``force_on_object`` / ``moment_on_object``: what the holding constraint applies to the
    object (world frame; the moment about ``squeeze.point``); the fingers' squeeze supplies
    ``squeeze.net_force`` / ``net_moment`` of it by normal force, friction the rest. ``axis``:
    the closing axis (unit, world). Friction's tangential part (across the closing axis; along
    it the fingers push, they do not rub) against ``mu N``, its moment about the closing axis
    against ``mu N TORSION_ARM_M``; moments about the other axes are carried by the pads'
    pressure distribution.
    """
    return math.hypot(*load_parts(force_on_object, moment_on_object, squeeze, mu, axis))


def load_parts(force_on_object, moment_on_object, squeeze: Squeeze, mu: float, axis) -> tuple[float, float]:
    """:func:`load_ratio`'s two parts: the tangential load over ``mu N`` and the torsion over
    ``mu N TORSION_ARM_M`` (signed: + about ``axis``); ``(inf, inf)`` without a squeeze."""
    u = np.asarray(axis, float)
    cap = mu * squeeze.normal_n
    if cap <= 0.0:
        return math.inf, math.inf
    fric = np.asarray(force_on_object, float) - squeeze.net_force
    tangential = fric - float(fric @ u) * u
    torsion = float((np.asarray(moment_on_object, float) - squeeze.net_moment) @ u)
    return float(np.linalg.norm(tangential)) / cap, torsion / (cap * TORSION_ARM_M)
