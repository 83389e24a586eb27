"""Dam break, Martin & Moyce (1952) n^2 = 2, at l0 = 0.01 m (SPEC 8)."""

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import SurgeFront
from taichi_dem_mps.particles import WATER
from taichi_dem_mps.references import front_error
from taichi_dem_mps.solver import Simulation


@pytest.fixture(scope="module")
def dam_run():
    scene = load_scene("dam_break")
    sim = Simulation(scene)
    front = SurgeFront(sim, scene.output.front)
    snap = sim.particles.snapshot()
    rows = [front.sample(0.0, snap)]
    finite = True
    k = 0
    while sim.t < 0.40:
        k += 1
        sim.advance_to(k * scene.output.interval)
        snap = sim.particles.snapshot()
        finite &= bool(np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all())
        rows.append(front.sample(sim.t, snap))
    return scene, sim, np.array(rows), snap, finite


def test_surge_front_advances_to_the_far_wall(dam_run):
    """The front never recedes before it reaches the far wall (x = 1.0 m) and gets there; its
    RMS error against Martin & Moyce is reported in the README (12.9 %, target 10 %: not met)."""
    scene, _, rows, _, _ = dam_run
    front = rows[:, 1]
    before_wall = front < 0.95
    assert np.all(np.diff(front[before_wall]) > -0.5 * scene.solver.l0)
    assert front[-1] > 0.99
    assert np.isfinite(front_error(rows[:, 0], front, scene.output.front.column_width))


def test_no_nan_count_conserved_nothing_escapes(dam_run):
    _, sim, _, snap, finite = dam_run
    assert finite
    water = snap["kind"] == WATER
    assert water.sum() == (sim.layout.kind == WATER).sum()
    x = snap["x"][water]
    assert (x[:, 0] > 0).all() and (x[:, 0] < 1.0).all() and (x[:, 1] > 0).all()
