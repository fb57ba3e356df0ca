"""The simulated bin-picking cell: bin, heap, deposit box, top-down camera, parallel-jaw gripper.

One :class:`BinWorld` owns one fresh ``BulletClient(DIRECT)``; every PyBullet call goes through
it (never the implicit default client). Units: metres, kilograms, seconds, radians (the grasp
pipeline works in mm; conversions happen here).

Layout (world frame, z up): the bin's inner floor is the square-ish rectangle
``|x| <= BIN_HALF_X``, ``|y| <= BIN_HALF_Y`` at ``z = 0`` with vertical walls ``WALL_HEIGHT``
high; the deposit box is beside it at ``x = DEPOSIT_X``; the camera looks straight down from
``CAMERA_Z`` with an orthographic projection covering ``VIEW_HALF_X`` x ``VIEW_HALF_Y``. From
simulator version 5 the bin (with the camera's view and the deposit box's place) is sized to
the part, as a cell is given a tote its parts fit in (:class:`Cell`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from shared.evaluation import SimSettings
from shared.objects import ObjectSpec
from worker.sim.assets import ObjectAssets
from worker.sim.pipeline import FINGER_THICKNESS_MM, FINGER_WIDTH_MM, PAD_HALF_MM, Candidate, ImageGeometry

BIN_HALF_X = 0.15
BIN_HALF_Y = 0.11
WALL_HEIGHT = 0.12
WALL_THICK = 0.015
DEPOSIT_X = 0.40  # centre of the deposit box (outside the camera's view)
DEPOSIT_HALF = 0.08
GROUND_DEPTH = 0.10  # the room's floor lies this far below the bin's floor
CAMERA_Z = 1.0
VIEW_HALF_X = 0.18
VIEW_HALF_Y = 0.135
RASTER_MAX_EDGE_MM = 15.0  # triangles are split to this size once, for the depth rasteriser
#: an object's depth layer is redrawn only when it moved (any point) more than this since it was
#: drawn: under half a pixel (1.125 mm) and under the sensor noise (0.8 mm sd); a woken heap
#: creeps by tenths of a mm per attempt and would otherwise be redrawn every frame
RASTER_POSE_TOL_MM = 0.5
DEPTH_NOISE_MM = 0.8  # Gaussian sensor noise (sd) added to every height pixel
#: an object is "escaped" (physics blow-up) beyond this distance from the bin centre (m)
WORLD_RADIUS = 3.0
#: or moving faster than this (m/s)
MAX_SPEED = 30.0
#: gripper geometry (m)
FINGER_LEN = 0.08
#: version 4's fingers: long enough that the palm stays above the bin's walls with the tips on its
#: floor (the 80 mm fingers put the 140 mm palm below the wall tops, so it hit a wall on every
#: grasp within 70 mm of one)
FINGER_LEN_V4 = 0.15
PALM_HALF = (0.07, 0.02, 0.01)
MAX_HALF_OPENING = 0.052
FINGER_FRICTION = 1.0
PARK = (0.0, 1.5, 1.0)  # where the gripper waits, far outside the camera view
#: motion profile
DESCENT_SPEED = 0.25  # m/s
CLEARANCE_ABOVE = 0.02  # the gripper is teleported this far above the peak before descending
GUARD_FORCE = 12.0  # N: force-guarded descent stops above this total contact force
CLOSE_SPEED = 0.4  # m/s per finger
CLOSE_TIME = 0.15  # s
LIFT_HEIGHT = 0.10
LIFT_SPEED = 0.4
HOLD_TIME = 0.1
TRANSPORT_ACCEL = 10.0  # m/s^2, bang-bang horizontal move of the acceleration test
TRANSPORT_TIME = 0.2
#: while carrying, collisions with the frozen heap return once a carried body fell this far (m)
ISOLATION_DROP = 0.02
SLIP_LIMIT = 0.02  # m: moving more than this relative to the gripper after the lift is a slip
SETTLE_SPEED = 0.02  # m/s (and rad/s x 0.05 m): below this the heap counts as settled


class PhysicsBlowUp(Exception):
    """Internal: an object has a NaN pose, left the world, or moves absurdly fast."""


class TimeLimitReached(Exception):
    """Internal: the evaluation's wall-clock limit passed (checked between physics steps)."""


@dataclass
class StepClock:
    """Counts simulated steps and enforces the evaluation's wall-clock deadline."""

    dt: float
    deadline: float  # time.monotonic() value
    steps: int = 0

    def tick(self, n: int = 1) -> None:
        self.steps += n
        if time.monotonic() > self.deadline:
            raise TimeLimitReached()


#: PyBullet functions called thousands of times per evaluation (every step or every object)
_HOT_CALLS = (
    "stepSimulation", "getBasePositionAndOrientation", "getBaseVelocity", "changeConstraint",
    "getContactPoints", "changeDynamics", "resetBasePositionAndOrientation", "resetBaseVelocity",
    "setCollisionFilterPair", "getJointState", "resetJointState", "setJointMotorControl2", "getAABB",
)


def _bind_hot_calls(client) -> None:
    """Bind ``client``'s hot PyBullet functions to its physics client id once.

    ``BulletClient.__getattr__`` builds a new ``functools.partial(f, physicsClientId=id)`` on
    every attribute access (~2 us, thousands of times per evaluation); storing the same partial
    on the instance makes later look-ups plain attribute reads. The calls are unchanged.
    """
    import functools

    import pybullet

    for name in _HOT_CALLS:
        client.__dict__[name] = functools.partial(getattr(pybullet, name), physicsClientId=client._client)


#: the depth rasteriser's copy of a visual mesh, per file (path, size, mtime): computed once
#: per process instead of once per evaluation (a few entries: one per object evaluated)
_RASTER_MESHES: dict[tuple, tuple[np.ndarray, float]] = {}


def _raster_mesh(visual_file) -> tuple[np.ndarray, float]:
    """``(verts, radius)``: the visual mesh as unindexed triangles ``(3T, 3)`` in mm (body frame,
    read-only, long edges split for the rasteriser) and its radius (mm) around the origin (COM)."""
    import os

    st = os.stat(visual_file)
    key = (str(visual_file), st.st_size, st.st_mtime_ns)
    hit = _RASTER_MESHES.get(key)
    if hit is None:
        import trimesh

        from worker.sim.raster import split_long_edges

        vm = trimesh.load(visual_file, force="mesh", process=False)
        tris = np.asarray(vm.vertices, float)[np.asarray(vm.faces, np.int64)] * 1000.0  # (T, 3, 3) mm
        tris = tris[np.asarray(vm.face_normals)[:, 2] > -0.999]  # faces pointing straight down never show
        tris = split_long_edges(tris, RASTER_MAX_EDGE_MM)
        verts = np.ascontiguousarray(tris.reshape(-1, 3))  # (3T, 3): unindexed triangles, mm
        verts.flags.writeable = False
        radius = float(np.linalg.norm(verts, axis=1).max())  # the origin is the COM
        if len(_RASTER_MESHES) >= 32:
            _RASTER_MESHES.clear()
        hit = _RASTER_MESHES[key] = (verts, radius)
    return hit


@dataclass
class GraspResult:
    """What happened to one executed grasp (see :meth:`BinWorld.execute_grasp`)."""

    status: str  # "delivered" | "dropped" | "missed"
    reason: str
    body: int | None = None
    sim_time_s: float = 0.0
    #: version 5: the centres (x, y mm) of the candidates this grasp tried and failed with
    failed_at_mm: tuple[tuple[float, float], ...] = ()


#: version 5: the longest part the standard 300 x 220 mm bin takes; a longer part gets a bin
#: scaled by ``longest side / BIN_PART_REF_M`` in both directions (its heap of ten would otherwise
#: stand on end and wedge between the walls: 10 of 14 attempts on a 218 mm hammer failed at the
#: start of the lift, pulled against the heap with 6-13 times the grip's friction limit)
BIN_PART_REF_M = 0.12


@dataclass(frozen=True)
class Cell:
    """The cell's bin, camera view and deposit place (m): the standard cell scaled by ``scale``."""

    scale: float = 1.0

    @classmethod
    def for_part(cls, extents_m, sim_version: int) -> Cell:
        """Version 5 on: a bin the part fits in (:data:`BIN_PART_REF_M`); before: the standard cell."""
        if sim_version < 5:
            return cls()
        return cls(max(1.0, max(float(e) for e in extents_m) / BIN_PART_REF_M))

    @property
    def bin_half_x(self) -> float:
        return BIN_HALF_X * self.scale

    @property
    def bin_half_y(self) -> float:
        return BIN_HALF_Y * self.scale

    @property
    def view_half_x(self) -> float:
        return VIEW_HALF_X * self.scale

    @property
    def view_half_y(self) -> float:
        return VIEW_HALF_Y * self.scale

    @property
    def deposit_x(self) -> float:
        """As far beyond the bin's wall as in the standard cell (outside the camera's view)."""
        return DEPOSIT_X + (self.scale - 1.0) * BIN_HALF_X


@dataclass
class BinWorld:
    """A fresh physics world for one evaluation; build with :meth:`create`."""

    client: object  # pybullet_utils.bullet_client.BulletClient
    settings: SimSettings
    spec: ObjectSpec
    assets: ObjectAssets
    rng: np.random.Generator
    clock: StepClock
    bodies: list[int] = field(default_factory=list)
    gripper: int = -1
    grip_cid: int = -1
    geometry: ImageGeometry | None = None
    _view: list[float] = field(default_factory=list)
    _proj: list[float] = field(default_factory=list)
    _col: int = -1
    _vis: int = -1
    _static_h: np.ndarray | None = None
    _raster_cache: dict = field(default_factory=dict)
    _wall_boxes: list = field(default_factory=list)
    _mesh_v: np.ndarray | None = None
    _mesh_radius_mm: float = 0.0
    _isolation: tuple | None = None  # (held bodies, frozen bodies, held z at the start) while carrying
    _isolated: bool = False
    cell: Cell = field(default_factory=Cell)

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(
        cls, spec: ObjectSpec, assets: ObjectAssets, settings: SimSettings, seed: int, deadline: float
    ) -> BinWorld:
        from worker.sim.assets import stdout_to_stderr

        with stdout_to_stderr():
            import pybullet
            from pybullet_utils import bullet_client

            client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        _bind_hot_calls(client)
        w = cls(client, settings, spec, assets, np.random.default_rng(seed), StepClock(settings.dt, deadline),
                cell=Cell.for_part(assets.extents_m, settings.sim_version))
        c = client
        c.resetSimulation()
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(
            fixedTimeStep=settings.dt,
            numSolverIterations=settings.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
        )
        w._build_bin()
        w._build_gripper()
        w._build_camera()
        w._col = c.createCollisionShapeArray(
            shapeTypes=[pybullet.GEOM_MESH] * len(assets.hull_files),
            fileNames=[str(f) for f in assets.hull_files],
        )
        w._vis = c.createVisualShape(pybullet.GEOM_MESH, fileName=str(assets.visual_file), rgbaColor=[0.8, 0.5, 0.2, 1])
        w._mesh_v, w._mesh_radius_mm = _raster_mesh(assets.visual_file)
        if w._col < 0 or w._vis < 0:
            from shared.errors import MeshError

            raise MeshError(f"PyBullet could not load the meshes of {spec.name!r} from {assets.visual_file.parent}")
        return w

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already disconnected: nothing to release
            pass

    def _static_box(self, half, pos, rgba=(0.55, 0.55, 0.6, 1), visible: bool = True) -> int:
        import pybullet

        c = self.client
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        if visible and abs(pos[0]) < self.cell.deposit_x - DEPOSIT_HALF - 0.05:  # in the camera's view
            self._wall_boxes.append((np.asarray(half, float), np.asarray(pos, float)))
        if visible:
            vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=list(rgba))
        else:  # no visual given, PyBullet would draw the collision box: draw a speck far below
            vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=[1e-4] * 3, visualFramePosition=[0, 0, -1.0])
        return c.createMultiBody(0, col, vis, basePosition=pos, useMaximalCoordinates=True)

    def _build_bin(self) -> None:
        t, hx, hy, hz = WALL_THICK, self.cell.bin_half_x, self.cell.bin_half_y, WALL_HEIGHT / 2
        # floor (its top face is z = 0; thick, so nothing tunnels through; not rendered: an
        # empty pixel reads as floor, and not drawing it halves TinyRenderer's time) and walls
        self.bin_parts = [
            self._static_box([hx + 2 * t, hy + 2 * t, 0.05], [0, 0, -0.05], visible=False),
            self._static_box([t, hy + 2 * t, hz], [hx + t, 0, hz]),
            self._static_box([t, hy + 2 * t, hz], [-hx - t, 0, hz]),
            self._static_box([hx, t, hz], [0, hy + t, hz]),
            self._static_box([hx, t, hz], [0, -hy - t, hz]),
        ]
        self.floor = self.bin_parts[0]
        # the room's floor, 10 cm below the bin's: catches objects that bounce out (hidden)
        self.ground = self._static_box([2.0, 2.0, 0.05], [0, 0, -GROUND_DEPTH - 0.05], visible=False)
        d, dh, dx = DEPOSIT_HALF, 0.04, self.cell.deposit_x
        self.deposit_parts = [
            self._static_box([d, d, t], [dx, 0, -t], (0.3, 0.6, 0.3, 1)),
            self._static_box([t, d, dh], [dx + d + t, 0, dh]),
            self._static_box([t, d, dh], [dx - d - t, 0, dh]),
            self._static_box([d, t, dh], [dx, d + t, dh]),
            self._static_box([d, t, dh], [dx, -d - t, dh]),
        ]
        for b in self.bin_parts + self.deposit_parts:
            self.client.changeDynamics(b, -1, lateralFriction=0.6)

    def _build_gripper(self) -> None:
        import pybullet

        c = self.client
        ft, fw = FINGER_THICKNESS_MM / 2000.0, FINGER_WIDTH_MM / 2000.0
        palm_col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=list(PALM_HALF))
        palm_vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(PALM_HALF), rgbaColor=[0.2, 0.2, 0.8, 1])
        fhalf = [ft, fw, self.finger_len / 2]
        f_col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=fhalf)
        f_vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=fhalf, rgbaColor=[0.1, 0.1, 0.6, 1])
        # finger link frames sit at the joint; the box centre is offset so that joint value q is
        # the distance of the inner finger face from the gripper axis. Base frame: palm centre;
        # finger tips are at z = -(PALM_HALF[2] + finger_len) in the base frame.
        zc = -(PALM_HALF[2] + self.finger_len / 2)
        self.gripper = c.createMultiBody(
            baseMass=0.6,
            baseCollisionShapeIndex=palm_col,
            baseVisualShapeIndex=palm_vis,
            basePosition=list(PARK),
            linkMasses=[0.05, 0.05],
            linkCollisionShapeIndices=[f_col, f_col],
            linkVisualShapeIndices=[f_vis, f_vis],
            linkPositions=[[ft, 0, zc], [-ft, 0, zc]],
            linkOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0], [0, 0, 0]],
            linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkParentIndices=[0, 0],
            linkJointTypes=[pybullet.JOINT_PRISMATIC, pybullet.JOINT_PRISMATIC],
            linkJointAxis=[[1, 0, 0], [-1, 0, 0]],
        )
        for j in (0, 1):
            c.changeDynamics(self.gripper, j, lateralFriction=FINGER_FRICTION, spinningFriction=0.002,
                             frictionAnchor=1, jointLowerLimit=0.0, jointUpperLimit=MAX_HALF_OPENING,
                             jointLimitForce=200)
            c.setJointMotorControl2(self.gripper, j, pybullet.VELOCITY_CONTROL, targetVelocity=0, force=0)
        self.grip_cid = c.createConstraint(
            self.gripper, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], list(PARK)
        )
        c.changeConstraint(self.grip_cid, list(PARK), maxForce=400)

    def _build_camera(self) -> None:
        """A perspective camera straight above the bin (TinyRenderer has no orthographic mode
        that keeps depth); :meth:`render_height_mm` re-projects its depth into an orthographic
        height map on the pipeline's square pixel grid."""
        c = self.client
        self._view = list(c.computeViewMatrix([0, 0, CAMERA_Z], [0, 0, 0], [0, 1, 0]))
        self._near, self._far = CAMERA_Z - WALL_HEIGHT - 0.25, CAMERA_Z + 0.05
        wpx, hpx = self.settings.image_width, self.settings.image_height
        vhx, vhy = self.cell.view_half_x, self.cell.view_half_y
        fov = 2.0 * math.degrees(math.atan(vhy / CAMERA_Z))
        self._proj = list(c.computeProjectionMatrixFOV(fov, wpx / hpx, self._near, self._far))
        P = np.asarray(self._proj, float).reshape(4, 4)  # column-major: P[0,0], P[1,1] are the focal terms
        self._fx, self._fy = float(P[0, 0]), float(P[1, 1])
        px_mm = 2000.0 * vhx / wpx
        rr, cc = np.mgrid[0:hpx, 0:wpx]
        self._ndc_x = (2.0 * (cc + 0.5) / wpx - 1.0)
        self._ndc_y = (1.0 - 2.0 * (rr + 0.5) / hpx)
        xw = -vhx * 1000 + (cc + 0.5) * px_mm
        yw = vhy * 1000 - (rr + 0.5) * px_mm
        roi = (np.abs(xw) < self.cell.bin_half_x * 1000) & (np.abs(yw) < self.cell.bin_half_y * 1000)
        self.geometry = ImageGeometry(-vhx * 1000, vhy * 1000, px_mm, (0.0, 0.0), roi)

    # ------------------------------------------------------------------ heap
    def _random_drop_pose(self, z: float) -> tuple[list[float], list[float]]:
        m = 0.6 * max(self.assets.extents_m[:2]) / 2 + 0.01
        mx, my = max(self.cell.bin_half_x - m, 0.02), max(self.cell.bin_half_y - m, 0.02)
        pos = [float(self.rng.uniform(-mx, mx)), float(self.rng.uniform(-my, my)), z]
        q = self.rng.normal(size=4)
        q /= np.linalg.norm(q)
        return pos, [float(x) for x in q]

    def build_heap(self) -> None:
        """Drop ``n_instances`` objects one above the other into the bin and let them settle."""
        import pybullet

        c = self.client
        gap = max(self.assets.extents_m) + 0.01
        for i in range(self.settings.n_instances):
            pos, orn = self._random_drop_pose(WALL_HEIGHT * 0.5 + 0.05 + i * gap)
            b = c.createMultiBody(self.spec.mass_kg, self._col, self._vis, basePosition=pos, baseOrientation=orn,
                                  useMaximalCoordinates=True)
            c.changeDynamics(b, -1, lateralFriction=self.spec.friction, rollingFriction=0.0005,
                             spinningFriction=0.001, linearDamping=0.05, angularDamping=0.05, frictionAnchor=1,
                             activationState=pybullet.ACTIVATION_STATE_ENABLE_SLEEPING)
            self.bodies.append(b)
        self.settle(max_time=1.5 + 0.15 * self.settings.n_instances)
        for _ in range(3):  # objects that bounced out of the bin are dropped in again
            out = [b for b in self.bodies if not self.in_bin(b)]
            if not out:
                break
            for k, b in enumerate(out):
                self.refill(b, k)
            self.settle(max_time=1.0, wake=True)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.client.stepSimulation()
            self.clock.tick()

    def settle(self, max_time: float, min_time: float = 0.1, wake: bool = False) -> None:
        """Step until every object is still (checked every ``settings.settle_check_steps`` steps)
        or ``max_time`` passed; then put every object to sleep (they wake on contact). ``wake``:
        wake every object first."""
        import pybullet

        c = self.client
        if wake:
            for b in self.bodies:
                c.changeDynamics(b, -1, activationState=pybullet.ACTIVATION_STATE_WAKE_UP)
        steps_max = int(max_time / self.settings.dt)
        steps_min = int(min_time / self.settings.dt)
        every = self.settings.settle_check_steps
        done = 0
        while done < steps_max:
            self.step(every)
            done += every
            if done < steps_min:
                continue
            moving = False
            for b in self.bodies:
                v, wv = c.getBaseVelocity(b)
                if math.hypot(*v) > SETTLE_SPEED or 0.05 * math.hypot(*wv) > SETTLE_SPEED:
                    moving = True
                    break
            if not moving:
                break
        self.check_sanity()
        for b in self.bodies:
            c.changeDynamics(b, -1, activationState=pybullet.ACTIVATION_STATE_SLEEP)

    def check_sanity(self) -> None:
        """Raise :class:`PhysicsBlowUp` if any object has a NaN pose, escaped, or flies."""
        c = self.client
        for i, b in enumerate(self.bodies):
            pos, orn = c.getBasePositionAndOrientation(b)
            v, _ = c.getBaseVelocity(b)
            if not all(math.isfinite(x) for x in (*pos, *orn, *v)):
                raise PhysicsBlowUp(f"object {i} has a non-finite pose or velocity {pos}")
            if math.hypot(*pos) > WORLD_RADIUS or pos[2] < -0.5:
                raise PhysicsBlowUp(f"object {i} escaped the world (position {tuple(round(x, 3) for x in pos)})")
            if math.hypot(*v) > MAX_SPEED:
                raise PhysicsBlowUp(f"object {i} moves at {math.hypot(*v):.1f} m/s")

    def in_bin(self, b: int) -> bool:
        pos, _ = self.client.getBasePositionAndOrientation(b)
        return (abs(pos[0]) < self.cell.bin_half_x and abs(pos[1]) < self.cell.bin_half_y
                and -0.02 < pos[2] < WALL_HEIGHT + 0.3)

    def refill(self, b: int, level: int = 0) -> None:
        """Drop object ``b`` back into the bin from above (keeps the heap's size constant);
        ``level``: stack several refills one above the other so they never overlap."""
        import pybullet

        gap = max(self.assets.extents_m) + 0.01
        pos, orn = self._random_drop_pose(WALL_HEIGHT + 0.04 + level * gap)
        self.client.resetBasePositionAndOrientation(b, pos, orn)
        self.client.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0])
        self.client.changeDynamics(b, -1, activationState=pybullet.ACTIVATION_STATE_WAKE_UP)

    def reset_escaped(self) -> list[int]:
        """Refill every object whose pose is broken or outside the world; return their indices."""
        out = []
        c = self.client
        for i, b in enumerate(self.bodies):
            pos, orn = c.getBasePositionAndOrientation(b)
            v, wv = c.getBaseVelocity(b)
            finite = all(math.isfinite(x) for x in (*pos, *orn, *v, *wv))
            if not finite or math.hypot(*pos) > WORLD_RADIUS or pos[2] < -0.5 or math.hypot(*v) > MAX_SPEED:
                self.refill(b, len(out))
                out.append(i)
        return out

    def refill_outside(self, first_level: int = 0) -> int:
        """Drop every object that is not in the bin back in; return how many."""
        out = [b for b in self.bodies if not self.in_bin(b)]
        for k, b in enumerate(out):
            self.refill(b, first_level + k)
        return len(out)

    def shake(self) -> None:
        """Shake the bin: give every object a random kick (seeded), then let the heap settle."""
        import pybullet

        c = self.client
        for b in self.bodies:
            v = [float(self.rng.uniform(-0.4, 0.4)), float(self.rng.uniform(-0.4, 0.4)), float(self.rng.uniform(0.3, 0.8))]
            wv = [float(x) for x in self.rng.uniform(-4, 4, size=3)]
            c.changeDynamics(b, -1, activationState=pybullet.ACTIVATION_STATE_WAKE_UP)
            c.resetBaseVelocity(b, v, wv)
        self.settle(max_time=1.2, min_time=0.3)

    # ------------------------------------------------------------------ camera
    def _static_heights(self) -> np.ndarray:
        """Height map (mm) of the static scene: bin floor 0, wall tops, computed once."""
        if self._static_h is None:
            from worker.sim.raster import box_triangles, rasterize_max

            geo = self.geometry
            assert geo is not None
            hw = (self.settings.image_height, self.settings.image_width)
            base = np.zeros(hw)
            tris = np.concatenate([box_triangles(h, p) for h, p in self._wall_boxes])
            self._static_h = rasterize_max(tris, hw, geo.x0_mm, geo.y0_mm, geo.px_mm, base)
        return self._static_h

    def _pose_close(self, drawn, pose) -> bool:
        """True when ``pose`` moves no point of the object more than ``RASTER_POSE_TOL_MM``
        from where it was when its layer was drawn (``drawn``): the layer is then reused."""
        dp = math.dist(drawn[0], pose[0]) * 1000.0
        dot = min(1.0, abs(sum(a * b for a, b in zip(drawn[1], pose[1]))))
        angle = 2.0 * math.acos(dot)
        return dp + angle * self._mesh_radius_mm <= RASTER_POSE_TOL_MM

    def render_height_mm(self, *, noise: bool = True, rgb: bool = False):
        """Top-down orthographic height map ``(H, W)`` in mm above the bin floor (+ RGB if asked).

        Depth comes from :mod:`worker.sim.raster` (the objects' visual meshes at their current
        poses over the static bin); ``rgb=True`` also returns a ``(H, W, 3)`` uint8 TinyRenderer
        picture from the perspective camera (for people, not for the pipeline). Noise:
        Gaussian ``DEPTH_NOISE_MM`` sd from the world's RNG.
        """
        from worker.sim.raster import posed_vertices, rasterize_box

        c = self.client
        geo = self.geometry
        assert geo is not None
        hw = (self.settings.image_height, self.settings.image_width)
        # each object is drawn into its own layer (cropped to its footprint), kept while its
        # pose stays within RASTER_POSE_TOL_MM of the pose it was drawn at (sleeping or barely
        # moved objects); the max over the layers equals drawing them all at once
        height = self._static_heights().copy()
        for b in self.bodies:
            pose = c.getBasePositionAndOrientation(b)
            hit = self._raster_cache.get(b)
            if hit is None or not self._pose_close(hit[0], pose):
                verts = posed_vertices(self._mesh_v, pose[0], pose[1])  # (3T, 3) mm
                tris = verts.reshape(-1, 3, 3)  # the mesh is stored as unindexed triangles
                hit = (pose, rasterize_box(tris, hw, geo.x0_mm, geo.y0_mm, geo.px_mm))
                self._raster_cache[b] = hit
            box = hit[1]
            if box is not None:
                (r0, r1, c0, c1), layer = box
                np.maximum(height[r0:r1, c0:c1], layer, out=height[r0:r1, c0:c1])
        if noise:
            height = height + self.rng.normal(0.0, DEPTH_NOISE_MM, size=height.shape)
        if rgb:
            import pybullet

            wpx, hpx = self.settings.image_width, self.settings.image_height
            img = c.getCameraImage(wpx, hpx, self._view, self._proj, renderer=pybullet.ER_TINY_RENDERER,
                                   flags=pybullet.ER_NO_SEGMENTATION_MASK, shadow=0)
            colour = np.asarray(img[2], dtype=np.uint8).reshape(hpx, wpx, 4)[:, :, :3]
            return height, colour
        return height

    # ------------------------------------------------------------------ gripper
    def set_fingers(self, half_opening: float) -> None:
        import pybullet

        q = min(max(half_opening, 0.0), MAX_HALF_OPENING)
        for j in (0, 1):
            self.client.resetJointState(self.gripper, j, q, 0.0)
            self.client.setJointMotorControl2(self.gripper, j, pybullet.POSITION_CONTROL, targetPosition=q, force=50)

    def teleport(self, pos, orn) -> None:
        self.client.resetBasePositionAndOrientation(self.gripper, pos, orn)
        self.client.resetBaseVelocity(self.gripper, [0, 0, 0], [0, 0, 0])
        self.client.changeConstraint(self.grip_cid, list(pos), orn, maxForce=400)

    def friction_with_fingers(self) -> float:
        """The finger-object friction coefficient: Bullet multiplies the two bodies' lateral
        frictions (and caps the product at 10)."""
        return min(FINGER_FRICTION * self.spec.friction, 10.0)

    @property
    def finger_len(self) -> float:
        """The fingers' length (m): :data:`FINGER_LEN_V4` from simulator version 4 on."""
        return FINGER_LEN_V4 if self.settings.sim_version >= 4 else FINGER_LEN

    def tip_offset(self) -> float:
        """Height of the gripper base (palm centre) above its finger tips (m)."""
        return PALM_HALF[2] + self.finger_len

    def park(self) -> None:
        self.teleport(list(PARK), [0, 0, 0, 1])
        self.set_fingers(MAX_HALF_OPENING)

    def _contact_force(self) -> float:
        return sum(cp[9] for cp in self.client.getContactPoints(bodyA=self.gripper))

    def held_bodies(self) -> list[int]:
        """Objects touching both fingers."""
        a = {cp[2] for cp in self.client.getContactPoints(bodyA=self.gripper, linkIndexA=0)}
        b = {cp[2] for cp in self.client.getContactPoints(bodyA=self.gripper, linkIndexA=1)}
        return sorted(x for x in a & b if x in self.bodies)

    def touching(self) -> list[int]:
        return sorted({cp[2] for cp in self.client.getContactPoints(bodyA=self.gripper) if cp[2] in self.bodies})

    def _move(self, start, end, orn, duration: float, guard: bool = False) -> bool:
        """Move the gripper base along a straight line under physics; True if the guard tripped."""
        n = max(1, int(round(duration / self.settings.dt)))
        s, e = [float(x) for x in start], [float(x) for x in end]
        for k in range(1, n + 1):
            f = k / n
            p = [a + (b - a) * f for a, b in zip(s, e)]  # elementwise as s + (e - s) * f in numpy
            self.client.changeConstraint(self.grip_cid, p, orn, maxForce=400)
            self.step()
            if guard and self._contact_force() > GUARD_FORCE:
                return True
        return False

    def execute_grasp(self, cand: Candidate, force_n: float) -> GraspResult:
        """Run one grasp on ``cand`` (mm, world frame): teleport above it, force-guarded descent,
        close with ``force_n`` per finger, lift, hold, transport acceleration test.
        """
        import pybullet

        c = self.client
        steps0 = self.clock.steps
        orn = list(c.getQuaternionFromEuler([0, 0, cand.yaw_rad]))
        tip_off = self.tip_offset()  # base z - tip z
        x, y = cand.x_mm / 1000.0, cand.y_mm / 1000.0
        z_top = cand.top_mm / 1000.0 + CLEARANCE_ABOVE + tip_off
        z_goal = max(cand.grasp_mm - PAD_HALF_MM, 2.0) / 1000.0 + tip_off
        self.set_fingers(cand.opening_mm / 2000.0)
        self.teleport([x, y, z_top], orn)
        guard = self._move([x, y, z_top], [x, y, z_goal], orn, (z_top - z_goal) / DESCENT_SPEED, guard=True)
        base, _ = c.getBasePositionAndOrientation(self.gripper)
        # close: both fingers keep closing at the closing speed with a motor force limited to the
        # grip force, so they squeeze with force_n for as long as the grasp lasts; objects slide
        # when the load on the friction exceeds what that squeeze holds.
        for j in (0, 1):
            c.setJointMotorControl2(self.gripper, j, pybullet.VELOCITY_CONTROL, targetVelocity=-CLOSE_SPEED,
                                    force=force_n)
        for _ in range(int(CLOSE_TIME / self.settings.dt)):
            self.step()
            if self.held_bodies():
                self.step(2)
                break
        held0 = self.held_bodies()
        pre_z = {b: c.getBasePositionAndOrientation(b)[0][2] for b in self.bodies}
        lifted = [base[0], base[1], base[2] + LIFT_HEIGHT]
        self.end_isolation()  # set again by the lift's freeze
        try:
            if self.settings.freeze_when_clear:
                self._lift_freezing_when_clear(base, lifted, orn)
            else:
                self._move(base, lifted, orn, LIFT_HEIGHT / LIFT_SPEED)
                self.freeze_heap()
            return self._hold_and_transport(held0, pre_z, guard, lifted, orn, steps0)
        finally:
            self.set_isolated(False)

    def _load(self) -> set[int]:
        """The load: the objects touching the gripper, plus what touches them (a hooked ring)."""
        c = self.client
        load = set(self.touching())
        for h in sorted(load):
            load |= {cp[2] for cp in c.getContactPoints(bodyA=h) if cp[2] in self.bodies}
        return load

    def freeze_heap(self, load: set[int] | None = None) -> None:
        """Freeze (put to sleep) every object outside the load (:meth:`_load` when ``load`` is
        None) and isolate it from the gripper and the load (:meth:`set_isolated`), so that
        only what is carried is simulated; the heap settles after the gripper has gone."""
        import pybullet

        c = self.client
        held_now = self._load() if load is None else load
        frozen = [b for b in self.bodies if b not in held_now]
        for b in frozen:
            c.changeDynamics(b, -1, activationState=pybullet.ACTIVATION_STATE_SLEEP)
        # ... and keep it asleep: Bullet joins bodies whose bounding boxes overlap into one
        # simulation island and wakes the whole island, so the gripper and what it carries stop
        # colliding with the frozen heap until something falls out of the fingers (then the
        # heap is solid again before the falling object can reach it)
        self._isolation = (sorted(held_now), frozen,
                           {b: c.getBasePositionAndOrientation(b)[0][2] for b in held_now})
        self.set_isolated(True)

    def _clear_of_heap(self, load: set[int]) -> bool:
        """True when the gripper and ``load`` are above the rest of the heap: the lowest point of
        their bounding boxes lies higher than the highest point of every other object's box, so
        rising further they cannot touch it (only a falling load can, and that ends the isolation)."""
        c = self.client
        lowest = min(c.getAABB(self.gripper, link)[0][2] for link in (-1, 0, 1))
        for b in load:
            lowest = min(lowest, c.getAABB(b)[0][2])
        highest = max((c.getAABB(b)[1][2] for b in self.bodies if b not in load), default=-math.inf)
        return lowest > highest

    def _lift_freezing_when_clear(self, base, lifted, orn) -> None:
        """The lift of :meth:`execute_grasp` (same path and speed as :meth:`_move`), with the rest
        of the heap frozen (:meth:`freeze_heap`) as soon as the gripper and the load (what
        touches the gripper, and what touches that; possibly nothing) are above the rest of the
        heap (:meth:`_clear_of_heap`, checked every ``settings.settle_check_steps`` steps). From
        then on the lift steps like hold and transport (:meth:`step_carrying`); if they never
        clear the heap, it is frozen at the end of the lift (as without ``freeze_when_clear``)."""
        c = self.client
        n = max(1, int(round((LIFT_HEIGHT / LIFT_SPEED) / self.settings.dt)))
        s, e = [float(x) for x in base], [float(x) for x in lifted]
        every = self.settings.settle_check_steps
        frozen = False
        for k in range(1, n + 1):
            f = k / n
            p = [a + (b - a) * f for a, b in zip(s, e)]  # the same waypoints as _move
            c.changeConstraint(self.grip_cid, p, orn, maxForce=400)
            if frozen:
                self.step_carrying()
                continue
            self.step()
            if k % every == 0 and k < n:
                load = self._load()
                if self._clear_of_heap(load):
                    self.freeze_heap(load)
                    frozen = True
        if not frozen:
            self.freeze_heap()

    def end_isolation(self) -> None:
        """Forget the previous grasp's isolation (its collisions are restored already)."""
        self._isolation, self._isolated = None, False

    def set_isolated(self, on: bool) -> None:
        """Disable (``on``) or restore collisions between the gripper + held bodies and the
        frozen heap (``self._isolation``); restoring is done once."""
        if self._isolation is None or self._isolated == on:
            return
        c = self.client
        held, frozen, _ = self._isolation
        for o in frozen:
            for link in (-1, 0, 1):
                c.setCollisionFilterPair(self.gripper, o, link, -1, 0 if on else 1)
            for h in held:
                c.setCollisionFilterPair(h, o, -1, -1, 0 if on else 1)
        self._isolated = on

    def step_carrying(self, n: int = 1) -> None:
        """Step while the gripper carries its load over the frozen heap: collisions with the
        heap come back as soon as a carried body has fallen ``ISOLATION_DROP`` below where it was."""
        for _ in range(n):
            self.step()
            if self._isolated and self._isolation is not None:
                for b, z0 in self._isolation[2].items():
                    if self.client.getBasePositionAndOrientation(b)[0][2] < z0 - ISOLATION_DROP:
                        self.set_isolated(False)
                        break

    def _hold_and_transport(self, held0, pre_z, guard: bool, lifted, orn, steps0: int) -> GraspResult:
        c = self.client
        self.step_carrying(int(HOLD_TIME / self.settings.dt))
        held = [b for b in self.touching() if c.getBasePositionAndOrientation(b)[0][2] > pre_z.get(b, 0.0) + 0.5 * LIFT_HEIGHT]
        sim_t = lambda: (self.clock.steps - steps0) * self.settings.dt  # noqa: E731
        if not held:
            what = "closed on nothing" if not held0 else "lost during the lift"
            why = f"{what}{' (descent stopped by the force guard)' if guard else ''}"
            return GraspResult("missed", why, None, sim_t())
        body = held[0]
        rel0 = self._relative(body)
        z_lift = c.getBasePositionAndOrientation(body)[0][2]
        # transport acceleration test: bang-bang along +x towards the deposit box
        half = TRANSPORT_TIME / 2
        n = int(round(half / self.settings.dt))
        p0 = [float(x) for x in lifted]
        for k in range(1, 2 * n + 1):
            t = k * self.settings.dt
            d = 0.5 * TRANSPORT_ACCEL * t * t if t <= half else (
                TRANSPORT_ACCEL * half * half - 0.5 * TRANSPORT_ACCEL * (2 * half - t) ** 2)
            p = [p0[0] + d, p0[1] + 0.0, p0[2] + 0.0]  # elementwise as p0 + [d, 0, 0] in numpy
            c.changeConstraint(self.grip_cid, p, orn, maxForce=400)
            self.step_carrying()
        self.step_carrying(int(0.05 / self.settings.dt))
        still = body in self.touching() and c.getBasePositionAndOrientation(body)[0][2] > z_lift - 0.03
        slip = float(np.linalg.norm(self._relative(body) - rel0))
        if not still or slip > SLIP_LIMIT:
            why = "fell out of the fingers during transport" if not still else f"slipped {1000 * slip:.0f} mm in the fingers"
            return GraspResult("dropped", why, body, sim_t())
        return GraspResult("delivered", f"held ({1000 * slip:.0f} mm slip)", body, sim_t())

    def _relative(self, body: int) -> np.ndarray:
        """Position of ``body`` in the frame of the fingers' midpoint (the two fingers are not
        coupled, so a held object may travel sideways with both: that is not a slip)."""
        c = self.client
        g, go = c.getBasePositionAndOrientation(self.gripper)
        b, _ = c.getBasePositionAndOrientation(body)
        inv_p, inv_o = c.invertTransform(g, go)
        rel, _ = c.multiplyTransforms(inv_p, inv_o, b, [0, 0, 0, 1])
        mid = 0.5 * (c.getJointState(self.gripper, 0)[0] - c.getJointState(self.gripper, 1)[0])
        return np.asarray(rel, float) - np.array([mid, 0.0, 0.0])

    def release_to_deposit(self, body: int) -> None:
        """Carry a delivered object kinematically (nothing touches) into the deposit box."""
        self.client.resetBasePositionAndOrientation(body, [self.cell.deposit_x, 0.0, 0.03], [0, 0, 0, 1])
        self.client.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])
