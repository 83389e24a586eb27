"""The clast guard (clast_guard.py): a fluid particle whose centre has got into a member's
cell is put at the centre of the next free cell across the nearest face, losing its velocity
into the clast relative to the clast's motion; one that has not is left alone. And the landing
it was built for: cobbles settling onto the floor at l0 = 0.005 m, which blew up without it."""

import json

import numpy as np
import pytest

from taichi_dem_mps import runtime
from taichi_dem_mps.clast_guard import ClastGuard
from taichi_dem_mps.neighbours import CellList
from taichi_dem_mps.particles import BODY, SEDIMENT, WALL, WATER, Particles
from taichi_dem_mps.rigid import RigidBodies
from taichi_dem_mps.scene import main

L0 = 0.01
ANGLE = 0.3  # rad: the clast is turned, so the cells are found in its own frame
CLAST_V = np.array([0.1, -0.2])  # m/s
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # a 2 x 2 clast, in l0


def turned(local):
    c, s = np.cos(ANGLE), np.sin(ANGLE)
    return np.asarray(local, dtype=float) @ np.array([[c, s], [-s, c]]) * L0


def guarded(fluid_local, fluid_v, fluid_kind, walls_local=(), precision="float64"):
    """The guard run once on a turned 2 x 2 clast moving at CLAST_V, with fluid and wall particles
    at the given places of the clast's frame (in l0, member 0 at the origin): the fluid
    particles' places (clast frame, l0) and velocities after it, and how many it put back."""
    real = runtime.init("cpu", precision, threads=1)
    fluid_local, walls_local = np.reshape(fluid_local, (-1, 2)), np.reshape(walls_local, (-1, 2))
    others = np.vstack([fluid_local, walls_local])
    n, n_fluid = 4 + len(others), len(fluid_local)
    kind = np.array([BODY] * 4 + list(fluid_kind) + [WALL] * len(walls_local))
    v = np.vstack([np.tile(CLAST_V, (4, 1)), np.reshape(fluid_v, (-1, 2)), np.zeros((len(walls_local), 2))])
    x = np.vstack([SQUARE * L0, np.zeros((len(others), 2))])  # the others are placed below
    pt = Particles(n, real)
    pt.load(x, v, kind, np.full(n, 1000.0), np.full(n, 1e-6), np.array([0] * 4 + [-1] * len(others)))
    bodies = RigidBodies(pt, 1, L0, real)
    bodies.init_from_particles()  # the reference shape on the lattice, angle 0
    bodies.angle[0] = ANGLE
    bodies.place_members()  # turned about its centre
    x = pt.snapshot()["x"]
    origin = x[0]
    x[4:] = origin + turned(others)
    pt.x.from_numpy(x.astype(pt.x.to_numpy().dtype))
    cells = CellList(pt, (-0.1, -0.1), (0.1, 0.1), 3.1 * L0)
    cells.build()
    guard = ClastGuard(pt, cells, bodies, L0)
    guard.push_out()
    snap = pt.snapshot()
    back = (snap["x"][4:4 + n_fluid] - origin) @ np.linalg.inv(turned(np.eye(2)))
    return back, snap["v"][4:4 + n_fluid], int(guard.pushed[None])


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_fluid_in_a_members_cell_goes_to_the_next_free_cell(precision):
    # in member 1's cell (at (1, 0)), nearest its right face, moving into the clast
    xs, vs, pushed = guarded([[1.3, 0.1]], [[-1.0, 0.5]], [WATER], precision=precision)
    tol = 1e-5 if precision == "float32" else 1e-9
    assert pushed == 1
    assert np.allclose(xs[0], [2.0, 0.0], atol=tol)
    out = turned([1.0, 0.0]) / L0  # the right face's normal in the world
    assert abs((vs[0] - CLAST_V) @ out) < tol, "no motion into the clast relative to it"
    assert np.allclose(vs[0] - (vs[0] @ out) * out, np.array([-1.0, 0.5]) - (np.array([-1.0, 0.5]) @ out) * out,
                       atol=tol), "the motion along the face is kept"


def test_a_face_whose_next_cell_is_a_wall_is_passed_over():
    # the same particle, but a wall particle stands in the cell to the right: the bottom face next
    xs, _, pushed = guarded([[1.3, 0.1]], [[0.0, 0.0]], [SEDIMENT], walls_local=[[2.0, 0.0]])
    assert pushed == 1
    assert np.allclose(xs[0], [1.0, -1.0], atol=1e-9)


def test_fluid_outside_the_cells_is_left_alone():
    # beside a face (0.6 l0 off), under the gap between two members, off a corner
    x = [[1.6, 0.2], [0.5, -0.55], [1.55, 1.55]]
    v = [[-1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]]
    xs, vs, pushed = guarded(x, v, [WATER, WATER, SEDIMENT])
    assert pushed == 0
    assert np.allclose(xs, x, atol=1e-9) and np.array_equal(vs, np.array(v))


LANDING = """
name = "landing"
description = "Three cobbles of 48 particles settle 3.5, 6.5 and 9.5 cm onto the floor."
duration = 0.5
[solver]
l0 = 0.005
dt = 5e-4
[materials.water]
density = 1000.0
viscosity = 1e-6
[materials.stone]
density = 2650.0
viscosity = 1e-6
phase = "sediment"
[[walls]]
polygon = [[-0.05, -0.05], [0.35, -0.05], [0.35, 0.3], [0.3, 0.3], [0.3, 0.0], [0.0, 0.0],
           [0.0, 0.3], [-0.05, 0.3]]
[[fluids]]
material = "water"
box = [[0.0, 0.0], [0.3, 0.25]]
[[bodies]]
material = "stone"
particles = 48
centre = [0.05, 0.06]
[[bodies]]
material = "stone"
particles = 48
centre = [0.15, 0.09]
[[bodies]]
material = "stone"
particles = 48
centre = [0.25, 0.12]
"""


def test_cobbles_landing_on_the_floor_keep_the_water_out(tmp_path):
    """Without the guard this run stopped at 0.31 s: water squeezed under the last cobble to
    land slid into it and was shot out at 911 m/s (docs/validation.md, robustness)."""
    scene = tmp_path / "landing.toml"
    scene.write_text(LANDING)
    out = tmp_path / "out"
    assert main([str(scene), "--out", str(out), "--no-video", "--quiet", "--final-state"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["simulated_time_s"] >= 0.5
    assert summary["fluid_put_back_out_of_clasts"] > 0, "the landing squeezed water into a clast"
    final = np.load(out / "final_state.npz")
    x, kind, body = final["x"], final["kind"], final["body"]
    fluid = x[(kind == WATER)]
    for b in range(3):
        members = x[(kind == BODY) & (body == b)]
        assert members[:, 1].min() < 0.004, f"cobble {b} has come to the floor"
    members = x[kind == BODY]
    gaps = np.linalg.norm(fluid[:, None, :] - members[None, :, :], axis=2).min(axis=1)
    assert gaps.min() > 0.3 * 0.005, "no water particle sits on a member"
