"""A cobble and a block of sediment fluid released in still water (issue 3): both sink to the
bottom, the cobble keeps its shape, the total momentum of the closed tank stays bounded and
decays, and no particle enters a wall."""

import math

import numpy as np

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.particles import BODY, SEDIMENT, WATER
from taichi_dem_mps.solver import Simulation


def test_cobble_and_sediment_block_sink_to_the_bottom_of_a_closed_tank():
    sim = Simulation(load_scene("settling"))
    lay = sim.layout
    l0 = sim.scene.solver.l0
    moving = np.isin(lay.kind, (WATER, SEDIMENT, BODY))
    cobble = lay.body == 0
    sediment = lay.kind == SEDIMENT
    mass = sim.particles.rho.to_numpy() * l0 * l0
    solid_mass = mass[cobble | sediment].sum()
    start = sim.particles.snapshot()["x"]
    momentum = []
    for k in range(1, 21):
        sim.advance_to(0.1 * k)
        snap = sim.particles.snapshot()
        x, v = snap["x"], snap["v"]
        assert np.isfinite(x).all() and np.isfinite(v).all()
        momentum.append(float(np.linalg.norm((mass[moving, None] * v[moving]).sum(axis=0))))
        inside = x[moving]
        assert (inside[:, 0] > 0).all() and (inside[:, 0] < 0.6).all() and (inside[:, 1] > 0).all()
    # on the bottom: the cobble's centre two spacings up (it rests on its two lowest members),
    # the sediment spread into a layer a few particles deep
    assert x[cobble, 1].mean() < 2.5 * l0 and x[sediment, 1].mean() < 3.5 * l0
    d_now = np.linalg.norm(x[cobble, None] - x[None, cobble], axis=-1)
    d_start = np.linalg.norm(start[cobble, None] - start[None, cobble], axis=-1)
    np.testing.assert_allclose(d_now, d_start, atol=1e-9)
    # bounded: never more than the solids would carry falling the whole depth freely; decaying
    assert max(momentum) < solid_mass * math.sqrt(9.81 * 0.3)
    assert max(momentum[-5:]) < 0.5 * max(momentum)
