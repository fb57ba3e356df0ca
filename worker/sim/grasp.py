"""Simulator version 3's grasp controller: guarded descent, close and squeeze, friction-limited
hold (:mod:`worker.sim.hold`), lift, hold, transport test.

One grasp on the ranked candidates of one image (:func:`execute_grasp`):

1. **descent**: teleport (nothing touches) ``CLEARANCE_ABOVE`` above the candidate's peak with
   the fingers open to the candidate's opening, then descend under physics at
   ``DESCENT_SPEED``. The guard stops the descent when the surfaces under the gripper push it
   **up** by more than ``GUARD_PUSH_N`` (brushing the side of the target or of a neighbour does
   not stop it). Stopped with the tips less than ``MIN_PAD_OVERLAP_MM`` below the candidate's
   peak, the fingers have landed on something and cannot reach the object: the grasp is
   aborted before closing and the next candidate of the same image is tried (at most
   ``MAX_TRIES``); stopped lower, the fingers close where they are (a higher grip).
2. **close and squeeze**: both fingers close with the motor force limited to ``p2`` until both
   touch one object, then keep squeezing for ``SQUEEZE_TIME``; the grip (normal forces,
   contact points) is read over its last ``SQUEEZE_AVG`` s. The object touching both fingers
   hardest is the one grasped; a finger that pushes with less than ``MIN_PAD_SHARE`` of ``p2``
   means no grasp.
3. **hold**: the object is held at the grasp point by friction up to the limit surface of that
   grip (:func:`worker.sim.hold.load_ratio`, checked every step once the object has risen
   ``ENGAGE_RISE`` and left the bin's floor); a sustained overload (the load averaged over
   ``SLIP_TIME_S``) slips it out of the fingers.
4. **lift** out of the bin (the object's lowest point ``RIM_CLEARANCE`` above the walls,
   ``LIFT_HEIGHT`` at least), a smooth point-to-point move peaking at ``lift_accel`` (up, then
   braking; :func:`_move_profile`); the rest of the heap is
   frozen and isolated from the load (as in version 2, :meth:`BinWorld.freeze_heap`); **hold**
   ``HOLD_TIME``; **transport test**: a horizontal move of ``TRANSPORT_DISTANCE`` peaking at
   ``transport_accel``, then 0.05 s. The palm follows these paths exactly (a stiff, position
   controlled arm).

Outcomes: ``delivered`` (held to the end), ``dropped`` (it slipped after rising ``RISE_MIN``:
grasped, lost before the box — the paper's 0.5), ``missed`` (every descent landed on something,
closed on nothing or on two objects, one finger only, or it slipped before rising).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from worker.sim.hold import SLIP_TIME_S, TORSION_ARM_M, Squeeze, SqueezeMeter, load_parts, load_ratio
from worker.sim.pipeline import MIN_PAD_OVERLAP_MM, PAD_HALF_MM, Candidate

from worker.sim.world import WALL_HEIGHT

if TYPE_CHECKING:
    from worker.sim.world import BinWorld, GraspResult

DESCENT_SPEED = 0.25  # m/s
CLEARANCE_ABOVE = 0.02  # m above the peak where the descent starts
GUARD_PUSH_N = 8.0  # N of upward push on the gripper that stops the descent
MAX_TRIES = 3  # candidates of one image tried when descents are aborted
CLOSE_SPEED = 0.4  # m/s per finger
CLOSE_TIME = 0.2  # s: the longest close
APPROACH_GAP_MM = 8.0  # version 5: the fast close stops this far outside the seen cross-section
APPROACH_SPEED = 0.1  # m/s per finger: version 5's last few millimetres of the close
APPROACH_TIME = 0.6  # s: the longest slow close (version 5)
SQUEEZE_SUBSTEPS = 4  # version 5: physics substeps per step while the fingers squeeze
SQUEEZE_SOLVER_ITERATIONS = 50  # version 5: solver iterations while the fingers squeeze
SQUEEZE_TIME = 0.06  # s of squeezing after both fingers touch
SQUEEZE_AVG = 0.03  # s: the grip is averaged over the end of the squeeze
MIN_PAD_SHARE = 0.25  # each finger must push with at least this share of p2
LIFT_HEIGHT = 0.10  # m: the shortest lift
RIM_CLEARANCE = 0.03  # m: the lift ends with the object this far above the bin's walls
LIFT_ACCEL = 2.5  # m/s^2: the lift's peak acceleration (and braking)
HOLD_TIME = 0.1  # s
TRANSPORT_ACCEL = 5.0  # m/s^2: the transport test's peak horizontal acceleration
TRANSPORT_DISTANCE = 0.10  # m of the transport test's horizontal move
#: the grip is judged once the object has risen this much (m) and left the bin's floor: before,
#: the floor still carries it and the share of its weight the hold takes is a tug of war
#: between two rigid contacts, not a load
ENGAGE_RISE = 0.003
RISE_MIN = 0.01  # m: lost after rising this much is "dropped", before it "missed"
HOLD_MAX_FORCE = 500.0  # N: the holding constraint's own limit (far above any friction limit)
FINGER_LOCK_FORCE = 50.0  # N: the fingers hold their place while the object is held


class _Hold:
    """The friction-limited hold of one object (see :mod:`worker.sim.hold`).

    ``pivot`` (version 4): a torsion the pads cannot resist turns the object in the fingers
    about the closing axis instead of dropping it (rotational slip: a rim-held ring or a
    handle-held hammer swings until it hangs below the grasp), resisted by the friction torque
    the limit surface leaves beside the tangential load; only a tangential overload drops it.
    """

    def __init__(self, world: BinWorld, body: int, squeeze: Squeeze, mu: float, axis: np.ndarray,
                 pivot: bool = False) -> None:
        c = world.client
        self.world, self.body, self.squeeze, self.mu, self.axis = world, body, squeeze, mu, axis
        self.pivot, self.pivoting = pivot, False
        self._in_palm, self._in_obj = None, None
        palm_p, palm_q = c.getBasePositionAndOrientation(world.gripper)
        obj_p, obj_q = c.getBasePositionAndOrientation(body)
        point = [float(x) for x in squeeze.point]
        ip, iq = c.invertTransform(palm_p, palm_q)
        # the object's pose in the palm's frame: PyBullet's fixed constraint between a multibody
        # base and a rigid body keeps the child's orientation relative to the parent given as the
        # parent frame's orientation (with the child frame's identity); checked by the hold tests
        in_palm, rel_q = c.multiplyTransforms(ip, iq, point, obj_q)
        ip, iq = c.invertTransform(obj_p, obj_q)
        in_obj, _ = c.multiplyTransforms(ip, iq, point, [0, 0, 0, 1])
        import pybullet

        self.cid = c.createConstraint(world.gripper, -1, body, -1, pybullet.JOINT_FIXED, [0, 0, 0],
                                      in_palm, in_obj, rel_q, [0, 0, 0, 1])
        self._in_palm, self._in_obj = in_palm, in_obj
        c.changeConstraint(self.cid, maxForce=HOLD_MAX_FORCE)
        for link in (-1, 0, 1):
            c.setCollisionFilterPair(world.gripper, body, link, -1, 0)
        for j in (0, 1):
            q = c.getJointState(world.gripper, j)[0]
            c.setJointMotorControl2(world.gripper, j, pybullet.POSITION_CONTROL, targetPosition=q,
                                    force=FINGER_LOCK_FORCE)
        self.z0 = obj_p[2]
        self._engaged = False
        self._window: deque[np.ndarray] = deque(maxlen=max(1, int(round(SLIP_TIME_S / world.settings.dt))))
        self.worst = 0.0
        self.slipped = False

    def load(self) -> np.ndarray:
        """What the hold applies to the object this step: ``(6,)`` force (N) and moment (N m)
        about the grasp point, world frame (the constraint's reaction on the palm, negated)."""
        out = -np.asarray(self.world.client.getConstraintState(self.cid), float)
        return out if len(out) == 6 else np.concatenate([out, np.zeros(3)])  # a point hold: a force only

    def check(self) -> bool:
        """After a step: True while the grasp holds. The load, averaged over the last
        ``SLIP_TIME_S`` (the solver's step-to-step ringing averages out, a sustained overload does
        not), is judged on the limit surface once the object has left the bin's floor; above it
        the grasp slips and the object is released."""
        if self.slipped:
            return False
        if not self._engaged:
            if self.risen() < ENGAGE_RISE or self.world.client.getContactPoints(bodyA=self.body, bodyB=self.world.floor):
                return True
            self._engaged = True
        self._window.append(self.load())
        if len(self._window) < self._window.maxlen:
            return True
        mean = np.mean(self._window, axis=0)
        if self.pivoting:
            tangential, _ = load_parts(mean[:3], mean[3:], self.squeeze, self.mu, self.axis)
            r = tangential
        else:
            r = load_ratio(mean[:3], mean[3:], self.squeeze, self.mu, self.axis)
            if r > 1.0 and self.pivot:
                tangential, _ = load_parts(mean[:3], mean[3:], self.squeeze, self.mu, self.axis)
                if tangential <= 1.0:
                    self._start_pivot()
                    r = tangential
        self.worst = max(self.worst, r)
        if r > 1.0:
            self.release(open_fingers=True)
            self.slipped = True
        elif self.pivoting:
            self._turn(min(1.0, r))
        return not self.slipped

    def _start_pivot(self) -> None:
        """Swap the rigid hold for a point hold at the grasp point: from now on the object turns
        about the closing axis under what the pads' friction torque cannot resist."""
        import pybullet

        c = self.world.client
        c.removeConstraint(self.cid)
        self.cid = c.createConstraint(self.world.gripper, -1, self.body, -1, pybullet.JOINT_POINT2POINT, [0, 0, 0],
                                      self._in_palm, self._in_obj)
        c.changeConstraint(self.cid, maxForce=HOLD_MAX_FORCE)
        self._window.clear()
        self.pivoting = True

    def _turn(self, tangential: float) -> None:
        """One step of rotational slip: the pads allow no turn but about the closing axis, and
        brake that one with the friction torque the limit surface leaves beside the tangential
        load (``mu N TORSION_ARM_M sqrt(1 - t^2)``), never past standstill."""
        c = self.world.client
        u = self.axis
        lin, ang = c.getBaseVelocity(self.body)
        w = float(np.asarray(ang) @ u)
        brake = self.mu * self.squeeze.normal_n * TORSION_ARM_M * math.sqrt(max(0.0, 1.0 - tangential ** 2))
        dw = brake * self.world.settings.dt / self._inertia_about(u)
        w = math.copysign(max(0.0, abs(w) - dw), w)
        c.resetBaseVelocity(self.body, lin, [float(v) for v in w * u])

    def _inertia_about(self, u: np.ndarray) -> float:
        """The object's moment of inertia about an axis of direction ``u`` (world) through its
        centre of mass (kg m^2)."""
        c = self.world.client
        info = c.getDynamicsInfo(self.body, -1)
        diag, frame_q = np.asarray(info[2], float), info[4]
        _, q = c.getBasePositionAndOrientation(self.body)
        _, q_in = c.multiplyTransforms([0, 0, 0], q, [0, 0, 0], frame_q)
        axes = np.asarray(c.getMatrixFromQuaternion(q_in), float).reshape(3, 3)  # columns: principal axes
        return max(float(diag @ (axes.T @ u) ** 2), 1e-9)

    def risen(self) -> float:
        return self.world.client.getBasePositionAndOrientation(self.body)[0][2] - self.z0

    def release(self, open_fingers: bool) -> None:
        """End the hold: the object is free again (collisions with the fingers restored)."""
        if self.cid < 0:
            return
        import pybullet

        c = self.world.client
        c.removeConstraint(self.cid)
        self.cid = -1
        for link in (-1, 0, 1):
            c.setCollisionFilterPair(self.world.gripper, self.body, link, -1, 1)
        if open_fingers:
            for j in (0, 1):
                c.setJointMotorControl2(self.world.gripper, j, pybullet.VELOCITY_CONTROL,
                                        targetVelocity=CLOSE_SPEED, force=FINGER_LOCK_FORCE)


def _upward_push(world: BinWorld) -> float:
    """Total upward force (N) the surfaces touching the gripper push it with."""
    # contactNormalOnB points from B (what is touched) to A (the gripper): the push on the gripper
    return sum(cp[9] * cp[7][2] for cp in world.client.getContactPoints(bodyA=world.gripper))


def _descend(world: BinWorld, cand: Candidate, orn) -> tuple[list[float], bool] | str:
    """Teleport above ``cand`` and descend; the gripper base's position and whether the guard
    stopped it, or the reason the grasp was aborted (landed on something)."""
    c = world.client
    tip_off = world.tip_offset()
    x, y = cand.x_mm / 1000.0, cand.y_mm / 1000.0
    z_top = cand.top_mm / 1000.0 + CLEARANCE_ABOVE + tip_off
    tip_goal = max(cand.grasp_mm - PAD_HALF_MM, 2.0) / 1000.0
    z_goal = tip_goal + tip_off
    world.set_fingers(cand.opening_mm / 2000.0)
    world.teleport([x, y, z_top], orn)
    n = max(1, int(round((z_top - z_goal) / DESCENT_SPEED / world.settings.dt)))
    stopped = False
    for k in range(1, n + 1):
        f = k / n
        world.client.changeConstraint(world.grip_cid, [x, y, z_top + (z_goal - z_top) * f], orn, maxForce=400)
        world.step()
        if _upward_push(world) > GUARD_PUSH_N:
            stopped = True
            break
    base = [float(v) for v in c.getBasePositionAndOrientation(world.gripper)[0]]
    tip_mm = (base[2] - tip_off) * 1000.0
    if stopped and tip_mm > cand.top_mm - MIN_PAD_OVERLAP_MM:
        return (f"fingers landed on something {tip_mm - tip_goal * 1000.0:.0f} mm above the grasp height, "
                "too high to reach the object")
    return base, stopped


def _close(world: BinWorld, force_n: float, axis: np.ndarray) -> tuple[int, Squeeze] | str:
    """Close with ``force_n`` per finger and squeeze (closing ``axis``, unit, world); the
    grasped body and its grip, or why not (versions 3 and 4: the velocity motor, force-limited,
    closes and squeezes)."""
    _close_until_held(world, CLOSE_SPEED, force_n, CLOSE_TIME)
    return _grip(world, _squeeze_frames(world), force_n, axis)


def _close_until_held(world: BinWorld, speed: float, force_n: float, duration: float) -> None:
    """Both fingers close at ``speed`` under the force limit ``force_n`` until one object touches
    both, ``duration`` s at most."""
    import pybullet

    c, g = world.client, world.gripper
    for j in (0, 1):
        c.setJointMotorControl2(g, j, pybullet.VELOCITY_CONTROL, targetVelocity=-speed, force=force_n)
    for _ in range(int(round(duration / world.settings.dt))):
        world.step()
        if world.held_bodies():
            break


def _squeeze_frames(world: BinWorld) -> list[tuple[list, list]]:
    """Step through the squeeze (the motors keep pushing with their limit); each finger's contact
    points over its last ``SQUEEZE_AVG`` s."""
    c, g, dt = world.client, world.gripper, world.settings.dt
    n_sq, n_avg = max(1, int(round(SQUEEZE_TIME / dt))), max(1, int(round(SQUEEZE_AVG / dt)))
    frames: list[tuple[list, list]] = []
    for k in range(n_sq):
        world.step()
        if k >= n_sq - n_avg:
            frames.append((c.getContactPoints(bodyA=g, linkIndexA=0), c.getContactPoints(bodyA=g, linkIndexA=1)))
    return frames


def _close_v5(world: BinWorld, force_n: float, axis: np.ndarray, width_mm: float | None) -> tuple[int, Squeeze] | str:
    """Version 5's close, as a servo gripper's position-then-force grasp: each finger moves at
    ``CLOSE_SPEED`` to ``APPROACH_GAP_MM`` outside the seen cross-section ``width_mm`` (or until
    it touches something), closes the rest at ``APPROACH_SPEED`` under the force limit until both
    touch one object; the stalled motors then squeeze with their limit ``force_n`` while the
    physics is solved finely (``SQUEEZE_SUBSTEPS``, ``SQUEEZE_SOLVER_ITERATIONS``). Version 4's
    fingers met the part at full speed and knocked light parts out of the grasp. The grip is
    Bullet's contact forces, as before."""
    import pybullet

    c, g = world.client, world.gripper
    dt = world.settings.dt
    if width_mm is not None and math.isfinite(width_mm):
        target = (width_mm / 2.0 + APPROACH_GAP_MM) / 1000.0
        for j in (0, 1):
            c.setJointMotorControl2(g, j, pybullet.VELOCITY_CONTROL, targetVelocity=-CLOSE_SPEED, force=force_n)
        fast = {0, 1}
        for _ in range(int(round(CLOSE_TIME / dt))):
            world.step()
            for j in sorted(fast):
                if c.getJointState(g, j)[0] <= target or c.getContactPoints(bodyA=g, linkIndexA=j):
                    c.setJointMotorControl2(g, j, pybullet.VELOCITY_CONTROL, targetVelocity=-APPROACH_SPEED, force=force_n)
                    fast.discard(j)
            if not fast:
                break
    _close_until_held(world, APPROACH_SPEED, force_n, APPROACH_TIME)
    # the squeeze's contact forces solved finely (the grip is read from them): at the world's
    # step a light part between two motor-driven fingers is never brought to equilibrium (its
    # pads read 0.5 N of a 12 N squeeze on a 10 g cube, and it is squeezed out)
    c.setPhysicsEngineParameter(numSubSteps=SQUEEZE_SUBSTEPS, numSolverIterations=SQUEEZE_SOLVER_ITERATIONS)
    frames = _squeeze_frames(world)
    c.setPhysicsEngineParameter(numSubSteps=0, numSolverIterations=world.settings.solver_iterations)
    return _grip(world, frames, force_n, axis)


def _grip(world: BinWorld, frames: list[tuple[list, list]], force_n: float, axis: np.ndarray) -> tuple[int, Squeeze] | str:
    """The grasped body and its grip from the squeeze's last contact ``frames`` (per step: each
    finger's contact points), or why there is none."""
    c, g = world.client, world.gripper
    bodies = set(world.bodies)
    last = frames[-1]
    pad_n = [{}, {}]
    for pad in (0, 1):
        for cp in last[pad]:
            if cp[2] in bodies:
                pad_n[pad][cp[2]] = pad_n[pad].get(cp[2], 0.0) + cp[9]
    both = sorted(set(pad_n[0]) & set(pad_n[1]))
    if not both:
        if pad_n[0] and pad_n[1]:
            return "closed on two objects, one in each finger"
        return "closed on nothing" if not (pad_n[0] or pad_n[1]) else "closed with one finger on the object"
    body = max(both, key=lambda b: (min(pad_n[0][b], pad_n[1][b]), -b))
    meter = SqueezeMeter()
    for f0, f1 in frames:
        meter.add_step(([cp for cp in f0 if cp[2] == body], [cp for cp in f1 if cp[2] == body]))
    palm_p, palm_q = c.getBasePositionAndOrientation(g)
    q0, q1 = c.getJointState(g, 0)[0], c.getJointState(g, 1)[0]
    # finger 0 moves along the palm's +x, finger 1 along -x: their pads' midpoint
    centre, _ = c.multiplyTransforms(palm_p, palm_q, [0.5 * (q0 - q1), 0.0, 0.0], [0, 0, 0, 1])
    sq = meter.squeeze(axis, centre)
    if sq is None or min(sq.pad_normal_n) < MIN_PAD_SHARE * force_n:
        weak = 0.0 if sq is None else min(sq.pad_normal_n)
        return f"one finger barely touches the object ({weak:.1f} N of {force_n:.1f} N)"
    return body, sq


def _move_profile(distance: float, peak_accel: float, dt: float) -> list[tuple[float, float]]:
    """``(offset, speed)`` along a straight move of ``distance`` that starts and ends at rest with
    the cycloidal (sine-acceleration) profile of an arm's smooth point-to-point move:
    acceleration ``peak_accel * sin(2 pi t / T)`` with ``T = sqrt(2 pi distance / peak_accel)``,
    so no step in acceleration shakes the load; one pair per physics step."""
    total = math.sqrt(2.0 * math.pi * distance / peak_accel)
    n = max(2, int(round(total / dt)))
    out = []
    for k in range(1, n + 1):
        x = 2.0 * math.pi * k / n  # 2 pi t / T
        out.append((distance * (x - math.sin(x)) / (2.0 * math.pi), distance / total * (1.0 - math.cos(x))))
    return out


def _drive(world: BinWorld, pos: list[float], orn, vel: list[float]) -> None:
    """Put the palm where the arm's trajectory has it this step (the arm is stiff and position
    controlled: what the gripper carries or meets cannot push it off its path)."""
    c = world.client
    c.resetBasePositionAndOrientation(world.gripper, pos, orn)
    c.resetBaseVelocity(world.gripper, vel, [0.0, 0.0, 0.0])
    c.changeConstraint(world.grip_cid, pos, orn, maxForce=400)


def execute_grasp(world: BinWorld, candidates: Sequence[Candidate], force_n: float, mu: float, *,
                  lift_accel: float = LIFT_ACCEL, transport_accel: float = TRANSPORT_ACCEL,
                  pivot: bool = False, force_squeeze: bool = False) -> GraspResult:
    """One grasp with the best of ``candidates`` that the descent reaches (module docstring).

    ``force_n``: the fingers' squeeze (p2); ``mu``: the finger-object friction coefficient;
    ``pivot``: a torsion overload turns the object in the fingers instead of dropping it
    (version 4; :class:`_Hold`); ``force_squeeze``: version 5's close, fast to the seen width,
    slow the last millimetres, then a force-controlled squeeze of exactly ``force_n``
    (:func:`_close_v5`).
    """
    from worker.sim.world import GraspResult

    c = world.client
    steps0 = world.clock.steps
    sim_t = lambda: (world.clock.steps - steps0) * world.settings.dt  # noqa: E731

    aborted: list[str] = []
    tried: list[tuple[float, float]] = []
    reached = None
    for cand in list(candidates)[:MAX_TRIES]:
        tried.append((cand.x_mm, cand.y_mm))
        orn = list(c.getQuaternionFromEuler([0, 0, cand.yaw_rad]))
        got = _descend(world, cand, orn)
        if isinstance(got, str):
            aborted.append(got)
            continue
        reached = (cand, orn, got)
        break
    if reached is None:
        why = aborted[0] if aborted else "no candidate"
        return GraspResult("missed", f"descent aborted: {why} ({len(aborted)} tried)", None, sim_t(), tuple(tried))
    cand, orn, (base, guard) = reached
    axis = np.array([math.cos(cand.yaw_rad), math.sin(cand.yaw_rad), 0.0])
    closed = _close_v5(world, force_n, axis, cand.width_mm) if force_squeeze else _close(world, force_n, axis)
    if isinstance(closed, str):
        return GraspResult("missed", closed + (" (descent stopped by the force guard)" if guard else ""), None,
                           sim_t(), tuple(tried))
    body, squeeze = closed
    hold = _Hold(world, body, squeeze, mu, axis, pivot=pivot)
    # the arm carries on from where the palm is now (the contacts may have tilted it slightly)
    base, orn = (list(map(float, v)) for v in c.getBasePositionAndOrientation(world.gripper))
    world.end_isolation()
    try:
        def lost(phase: str) -> GraspResult:
            status = "dropped" if hold.risen() >= RISE_MIN or phase != "lift" else "missed"
            what = "slipped out as the lift began" if status == "missed" else f"slipped out of the fingers during the {phase}"
            return GraspResult(status, f"{what} (load {hold.worst:.2f} x the grip's limit; grip "
                               f"{squeeze.normal_n:.1f} N)", body, sim_t(), tuple(tried))

        # out of the bin: the object's lowest point RIM_CLEARANCE above the walls, LIFT_HEIGHT at least
        rise = max(LIFT_HEIGHT, WALL_HEIGHT + RIM_CLEARANCE - c.getAABB(body)[0][2])
        for d, v in _move_profile(rise, lift_accel, world.settings.dt):
            _drive(world, [base[0], base[1], base[2] + d], orn, [0.0, 0.0, v])
            world.step()
            if not hold.check():
                return lost("lift")
        lifted = [base[0], base[1], base[2] + rise]
        load = {body} | set(world.touching())
        for b in sorted(load):
            load |= {cp[2] for cp in c.getContactPoints(bodyA=b) if cp[2] in world.bodies}
        world.freeze_heap(load)
        for _ in range(int(round(HOLD_TIME / world.settings.dt))):
            _drive(world, lifted, orn, [0.0, 0.0, 0.0])
            world.step_carrying()
            if not hold.check():
                return lost("hold")
        end = list(lifted)
        if transport_accel > 0:
            for d, v in _move_profile(TRANSPORT_DISTANCE, transport_accel, world.settings.dt):
                end = [lifted[0] + d, lifted[1], lifted[2]]
                _drive(world, end, orn, [v, 0.0, 0.0])
                world.step_carrying()
                if not hold.check():
                    return lost("transport")
        for _ in range(int(round(0.05 / world.settings.dt))):
            _drive(world, end, orn, [0.0, 0.0, 0.0])
            world.step_carrying()
            if not hold.check():
                return lost("transport")
        return GraspResult("delivered", f"held (peak load {hold.worst:.2f} x the grip's limit; grip "
                           f"{squeeze.normal_n:.1f} N)", body, sim_t())
    finally:
        hold.release(open_fingers=False)
        world.set_isolated(False)
