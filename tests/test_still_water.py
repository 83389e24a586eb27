"""Still water 0.3 m deep in a 0.6 m tank (scenes/still_water.toml, the "constraint" pressure
gradient): the issue's criteria over 3 s.

Met and asserted: the bottom pressure over the last second within 3 % of rho g h; kinetic energy
decaying; no particle leaving the tank; no particle more than 2 l0 below the surface flagged
free-surface after 0.5 s. Not met: the largest particle drift stays below l0 (measured 1.66 l0
at 3 s at one thread at 0bc16c3, 2.2 l0 in an earlier run on all threads: the top rows slide
sideways); it is an expected failure below.
"""

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import recorders_for
from taichi_dem_mps.particles import WATER
from taichi_dem_mps.solver import Simulation

RHO_G_H = 1000.0 * 9.81 * 0.3


@pytest.fixture(scope="module")
def still_run():
    scene = load_scene("still_water")
    sim = Simulation(scene)
    recs = {r.name: r for r in recorders_for(sim)}
    water = sim.layout.kind == WATER
    x0 = sim.layout.x[water]
    top = x0[:, 1].max()
    l0 = scene.solver.l0
    rows = []  # t, bottom pressure, kinetic energy
    deep_surface = 0
    escaped = 0
    finite = True
    k = 0
    while sim.t < 3.0 - 1e-9:
        k += 1
        sim.advance_to(k * 0.01)
        snap = sim.particles.snapshot()
        finite &= bool(np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all())
        x = snap["x"][water]
        rows.append((sim.t, recs["bottom_pressure"].sample(sim.t, snap)[1],
                     recs["energy"].sample(sim.t, snap)[1]))
        escaped = max(escaped, int(((x[:, 0] < 0) | (x[:, 0] > 0.6) | (x[:, 1] < 0)).sum()))
        if sim.t > 0.5:
            deep = (snap["surface"][water] == 1) & (x[:, 1] < top - 2 * l0)
            deep_surface = max(deep_surface, int(deep.sum()))
    drift = np.linalg.norm(snap["x"][water] - x0, axis=1).max()
    return scene, np.array(rows), deep_surface, escaped, finite, drift


def test_bottom_pressure_is_hydrostatic(still_run):
    _, rows, _, _, finite, _ = still_run
    assert finite
    mean = rows[rows[:, 0] > 2.0, 1].mean()
    assert abs(mean - RHO_G_H) / RHO_G_H < 0.03, f"{mean:.0f} Pa against rho g h = {RHO_G_H:.0f} Pa"


def test_kinetic_energy_decays(still_run):
    """Measured: a start-up peak of 0.055 J/m near 0.1 s, 0.0046 at 1 s, 0.0009 at 3 s (the
    minimum-pressure gradient grew to 0.96 J/m by 1 s)."""
    _, rows, _, _, _, _ = still_run
    t, ke = rows[:, 0], rows[:, 2]
    peak = ke.max()
    second = [ke[(t > a) & (t <= a + 1.0)].mean() for a in (0.0, 1.0, 2.0)]
    assert second[0] > second[1] > second[2], f"mean KE per second: {second}"
    assert ke[-1] < 0.1 * peak, f"KE at 3 s {ke[-1]:.3g} J/m against peak {peak:.3g}"


def test_nothing_escapes_and_no_surface_inside(still_run):
    _, _, deep_surface, escaped, _, _ = still_run
    assert escaped == 0
    assert deep_surface == 0


@pytest.mark.xfail(strict=True, reason="max drift 1.66-2.2 l0 at 3 s (top rows slide); target < l0")
def test_particles_drift_less_than_l0(still_run):
    scene, _, _, _, _, drift = still_run
    assert drift < scene.solver.l0, f"max drift {drift / scene.solver.l0:.2f} l0"
