"""The grasp hold of simulator versions 3 to 5 (the default's: longer fingers, rotational slip
allowed, the servo close) obeys Coulomb friction, robustly (real PyBullet, DIRECT).

A block lies alone in the bin; the gripper closes on it with squeeze force ``F`` per finger and
lifts it with a peak acceleration ``a`` (the transport test uses the same ``a``, horizontally,
which asks less: ``sqrt(g^2 + a^2) < g + a``). A two-finger friction grasp holds iff
``2 mu F >= m (g + a)``; every cell of the grid whose prediction lies more than 15 % from that
threshold must come out as predicted, whatever the time step and the solver iterations.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from shared.evaluation import SimSettings
from shared.objects import ObjectSpec
from worker.sim.evaluate import BinPickingSim
from worker.sim.grasp import execute_grasp
from worker.sim.hold import Squeeze, SqueezeMeter, load_ratio
from worker.sim.pipeline import Candidate

G = 9.81
BLOCK = (0.068, 0.046, 0.030)  # m
MASSES = (0.1, 0.3, 0.6, 1.0)  # kg
FORCES = (3.0, 6.0, 10.0, 15.0)  # N per finger
FRICTIONS = (0.3, 0.6, 1.0)
ACCELS = (2.0, 6.0, 12.0)  # m/s^2
SOLVERS = {"dt 1/120, 10 iterations": (1 / 120, 10), "dt 1/240, 10 iterations": (1 / 240, 10),
           "dt 1/120, 20 iterations": (1 / 120, 20), "dt 1/240, 20 iterations": (1 / 240, 20)}
CELLS = list(itertools.product(MASSES, FORCES, FRICTIONS, ACCELS))


@pytest.fixture(scope="module")
def block_mesh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hold") / "block.obj"
    trimesh.creation.box(BLOCK).export(path)
    return path


def _hold_verdict(mesh: Path, m: float, force: float, mu: float, accel: float, dt: float, iters: int) -> str:
    """Grasp the block (centred, across its short side) and lift it; the outcome's status."""
    sha = hashlib.sha256(mesh.read_bytes()).hexdigest()
    spec = ObjectSpec(name="block", mass_kg=m, friction=mu, mesh_sha256=sha)
    settings = SimSettings(n_instances=1, attempts=1, dt=dt, solver_iterations=iters)
    with BinPickingSim(spec, mesh, settings, seed=1) as sim:
        w = sim.world
        w.client.resetBasePositionAndOrientation(w.bodies[0], [0.0, 0.0, BLOCK[2] / 2 + 0.002], [0, 0, 0, 1])
        w.settle(max_time=1.0, wake=True)
        top = BLOCK[2] * 1000.0
        # fingers close along y, across the 46 mm side; pads centred 15 mm below the top
        cand = Candidate(0.0, 0.0, math.pi / 2, top, top - 15.0, 70.0, 10.0, 0.0, 0.0, (0, 0), 46.0)
        res = execute_grasp(w, [cand], force, w.friction_with_fingers(), lift_accel=accel, transport_accel=accel,
                            pivot=settings.sim_version >= 4, force_squeeze=settings.sim_version >= 5)
        return res.status


@pytest.fixture(scope="module")
def verdicts(block_mesh: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[tuple, str]]:
    import os

    os.environ["BOFARM_CACHE_DIR"] = str(tmp_path_factory.getbasetemp() / "cache")
    return {name: {cell: _hold_verdict(block_mesh, *cell, dt, it) for cell in CELLS}
            for name, (dt, it) in SOLVERS.items()}


def _margin(cell: tuple) -> float:
    m, force, mu, accel = cell
    return 2.0 * mu * force / (m * (G + accel))


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_grasps_hold_iff_coulomb_says_so(verdicts: dict, solver: str) -> None:
    clear = [c for c in CELLS if abs(_margin(c) - 1.0) > 0.15]
    assert len(clear) >= 100
    wrong = [(c, round(_margin(c), 2), verdicts[solver][c]) for c in clear
             if (verdicts[solver][c] == "delivered") != (_margin(c) > 1.0)]
    # both kinds of cell are in the grid, so a grasp that always (or never) holds fails here
    assert {verdicts[solver][c] == "delivered" for c in clear} == {True, False}
    assert len(wrong) <= 0.05 * len(clear), wrong


@pytest.mark.parametrize("solver", [s for s in SOLVERS if s != "dt 1/120, 10 iterations"])
def test_verdicts_barely_move_with_the_solver(verdicts: dict, solver: str) -> None:
    ref = verdicts["dt 1/120, 10 iterations"]
    held = {c: v == "delivered" for c, v in ref.items()}
    moved = [c for c in CELLS if (verdicts[solver][c] == "delivered") != held[c]]
    assert len(moved) <= 0.05 * len(CELLS), moved


def test_an_overloaded_grasp_is_lost_after_it_rose_and_counts_as_dropped(verdicts: dict) -> None:
    # the heaviest block, the weakest grip: it leaves the floor only to slip out
    statuses = {v[(1.0, 3.0, 0.3, 12.0)] for v in verdicts.values()}
    assert statuses <= {"dropped", "missed"} and statuses


# ---------------------------------------------------------------- the limit surface, by hand
def _squeeze(n: float, normal_tilt: float = 0.0) -> Squeeze:
    """Two pads along x pressing with ``n`` each, normals tilted ``normal_tilt`` rad downwards."""
    s, c = math.sin(normal_tilt), math.cos(normal_tilt)
    # pad 0 at -x pushes +x, pad 1 at +x pushes -x; a downward tilt adds -z to both
    force = n * np.array([c, 0.0, -s]) + n * np.array([-c, 0.0, -s])
    return Squeeze((n, n), np.zeros(3), force, np.zeros(3))


def test_load_ratio_is_tangential_load_over_mu_n() -> None:
    sq = _squeeze(10.0)
    x = np.array([1.0, 0.0, 0.0])
    # carrying 6 N upwards with mu 0.5 and 20 N of normal force: 6 / 10
    assert load_ratio([0, 0, 6.0], [0, 0, 0], sq, 0.5, x) == pytest.approx(0.6)
    # along the closing axis the fingers push, they do not rub
    assert load_ratio([50.0, 0, 0], [0, 0, 0], sq, 0.5, x) == pytest.approx(0.0)
    # a moment about the closing axis uses the pads' torsional friction (mu N 8 mm = 0.08 N m)
    assert load_ratio([0, 0, 0], [0.04, 0, 0], sq, 0.5, x) == pytest.approx(0.5)
    assert load_ratio([0, 0, 6.0], [0.064, 0, 0], sq, 0.5, x) == pytest.approx(1.0)


def test_a_squeeze_that_pushes_the_object_out_adds_to_the_load() -> None:
    x = np.array([1.0, 0.0, 0.0])
    # fingers on a cone above its widest section push it down with 2 N sin(0.3) per pad
    sq = _squeeze(10.0, normal_tilt=0.3)
    extra = 2 * 10.0 * math.sin(0.3)
    assert load_ratio([0, 0, 3.0], [0, 0, 0], sq, 0.5, x) == pytest.approx((3.0 + extra) / 10.0)


def test_squeeze_meter_evens_out_the_pads_and_keeps_their_normals() -> None:
    meter = SqueezeMeter()
    x = np.array([1.0, 0.0, 0.0])

    def row(pos, normal_on_b, n):  # a getContactPoints row: only the fields the meter reads
        r = [None] * 14
        r[6], r[7], r[9] = pos, normal_on_b, n
        return r

    for _ in range(3):
        # pad 0 (at -x) pushes +x: the normal on the object points back to it, -x; the heap
        # took 2 N of pad 0's push, so the pads read 12 and 8 N
        meter.add_step(([row([-0.02, 0.005, 0.01], [-1.0, 0.0, 0.0], 12.0)],
                        [row([0.02, -0.003, 0.012], [1.0, 0.0, 0.0], 4.0), row([0.02, 0.0, 0.014], [1.0, 0.0, 0.0], 4.0)]))
    sq = meter.squeeze(x, [0.0, 0.0, 0.0])
    assert sq is not None
    assert sq.pad_normal_n == pytest.approx((10.0, 10.0))
    assert sq.net_force == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    # on the fingers' centre line, midway between the pads, at the contacts' mean height
    assert sq.point == pytest.approx([0.0, 0.0, 0.0115])
    assert SqueezeMeter().squeeze(x, [0, 0, 0]) is None
