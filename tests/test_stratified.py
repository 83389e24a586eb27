"""A layer of sediment fluid (specific gravity 2.65) under water, at rest for 3 s (issue 3): the
two-fluid pressure solve with the pair density keeps it at rest, and the bottom pressure is the
weight of both layers, rho_w g h_w + rho_s g h_s."""

import numpy as np

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import recorders_for
from taichi_dem_mps.particles import SEDIMENT, WATER
from taichi_dem_mps.solver import Simulation


def test_stratified_tank_stays_at_rest_with_the_weight_of_both_layers_on_the_bottom():
    sim = Simulation(load_scene("stratified"))
    bottom = {r.name: r for r in recorders_for(sim)}["bottom_pressure"]
    assert abs(bottom.hydrostatic - (1000.0 * 9.81 * 0.2 + 2650.0 * 9.81 * 0.1)) < 1e-6
    kind = sim.layout.kind
    moving = np.isin(kind, (WATER, SEDIMENT))
    l0 = sim.scene.solver.l0
    rms, pressures = {}, []
    for k in range(1, 31):
        sim.advance_to(0.1 * k)
        snap = sim.particles.snapshot()
        assert np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all()
        v = snap["v"][moving]
        rms[k] = float(np.sqrt((v ** 2).sum(axis=1).mean()))
        if sim.t > 2.0:
            pressures.append(bottom.sample(sim.t, snap)[1])
    mean = float(np.mean(pressures))
    assert abs(mean - bottom.hydrostatic) / bottom.hydrostatic < 0.03, (mean, bottom.hydrostatic)
    assert rms[30] < 0.01 and rms[30] < rms[5], rms  # at rest, and calmer than at 0.5 s
    x = snap["x"]
    # the layers stay layered: no sediment above the interface, no water below it (+- 1 l0)
    assert x[kind == SEDIMENT, 1].max() < 0.1 + l0 and x[kind == WATER, 1].min() > 0.1 - l0
    assert (x[moving, 0] > 0).all() and (x[moving, 0] < 0.6).all() and (x[moving, 1] > 0).all()
