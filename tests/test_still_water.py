"""Still water 0.3 m deep in a 0.6 m tank while its particles still sit on their lattice: the
pressure solve gives the hydrostatic bottom pressure.

Not yet shown (see the README's validation table): that the water stays at rest for 3 s. The
lattice disorders from the wall corners after about 0.25 s at every setting tried, and the RMS
speed settles near 0.05-0.1 m/s; the 3 s criteria of the issue are measured in the README.
"""

import numpy as np

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import recorders_for
from taichi_dem_mps.particles import WATER
from taichi_dem_mps.solver import Simulation


def test_bottom_pressure_is_hydrostatic_on_the_lattice():
    scene = load_scene("still_water")
    sim = Simulation(scene)
    bottom = {r.name: r for r in recorders_for(sim)}["bottom_pressure"]
    samples = []
    k = 0
    while sim.t < 0.2 - 1e-9:
        k += 1
        sim.advance_to(k * 0.01)
        snap = sim.particles.snapshot()
        assert np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all()
        if sim.t > 0.1:
            samples.append(bottom.sample(sim.t, snap)[1])
    rho_g_h = 1000.0 * 9.81 * 0.3
    mean = float(np.mean(samples))
    assert abs(mean - rho_g_h) / rho_g_h < 0.03, f"{mean:.0f} Pa against rho g h = {rho_g_h:.0f} Pa"
    water = snap["x"][snap["kind"] == WATER]
    assert len(water) == (sim.layout.kind == WATER).sum()
    assert (water[:, 0] > 0).all() and (water[:, 0] < 0.6).all() and (water[:, 1] > 0).all()
