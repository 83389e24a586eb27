"""Froude and Reynolds similarity, exactly (similarity.py): a scene scaled by 4 in length and 2
in time, every dimensional key by the power of 4 its unit takes, must run bit for bit as the
scene itself does, in its units. The factors are powers of two, so every product scales
without rounding: a length, speed, time or stress that any stage held in metres, seconds or
pascals instead of in l0, dt and the scene's own values would break it, as would a key whose
unit the schema misstates. One thread, so a run is repeatable at all."""

from dataclasses import replace

import numpy as np
import pytest

from taichi_dem_mps import dem
from taichi_dem_mps.config import load_scene
from taichi_dem_mps.scene import forget_earlier_runs
from taichi_dem_mps.similarity import POWERS, UNSCALED, scaled_scene

K = 4.0


def with_explicit_dashpots(scene):
    """The DEM dashpots the scene leaves to dem.py's calibrated constants, written into it, so
    that they scale too."""
    d = scene.dem
    return replace(scene, dem=replace(d, eta_n=dem.ETA_N if d.eta_n is None else d.eta_n,
                                      eta_s=dem.ETA_S if d.eta_s is None else d.eta_s))


def state_after(scene, steps, k):
    """Positions, velocities and pressures after ``steps`` steps of the scene scaled by k, in
    the unscaled scene's units, and the CG iterations."""
    from taichi_dem_mps.solver import Simulation
    forget_earlier_runs()
    sim = Simulation(scaled_scene(scene, k), threads=1)
    for _ in range(steps):
        sim.step()
    snap = sim.particles.snapshot()
    return snap["x"] / k, snap["v"] / k ** 0.5, snap["p"] / k, sim.pressure_iterations


def assert_same_run(scene, steps):
    for small, big in zip(state_after(scene, steps, 1.0), state_after(scene, steps, K)):
        assert np.array_equal(small, big)


# Each scene is started from its lattice (no packing run) and covers stages the others do not.
# Also measured equal, and left out to keep the suite short: the dam break (1000 steps), the
# settling cobble and block (300), a Bingham sediment fluid (200); the stages they run are
# among these scenes'.
CASES = {
    "lock_exchange": ((), 300),  # two fluids, densities and viscosities apart; walls, wall guard
    "sediment_fluid_cobbles_gravel": ((), 200),  # the landslide: clasts of two sizes in water, DEM, gauges
    "granular_collapse": ((), 300),  # dry: DEM between clasts and single grains, no fluid stage
    "sediment_fluid": (("materials.sediment.rheology=mu_i",), 200),  # mu(I): the implicit viscous step
}


@pytest.mark.parametrize("name", CASES)
def test_a_scene_four_times_the_size_runs_the_same_to_the_last_bit(name):
    settings, steps = CASES[name]
    assert_same_run(with_explicit_dashpots(load_scene(name, settings=settings)), steps)


def test_in_float32_too():
    assert_same_run(load_scene("lock_exchange").with_solver(precision="float32"), 300)


def test_the_packing_run_scales_too(tmp_path):
    """The settled pile (packing.py: its rest speed, times and gate) of the dry collapse."""
    from taichi_dem_mps.packing import packed_layout
    scene = with_explicit_dashpots(load_scene("granular_collapse"))
    small = packed_layout(scene, tmp_path, threads=1)
    big = packed_layout(scaled_scene(scene, K), tmp_path, threads=1)
    assert small.steps == big.steps
    assert np.array_equal(small.layout.x, big.layout.x / K)


def test_a_property_left_unscaled_breaks_it():
    """The check has teeth: the water's viscosity kept at 1e-6 m^2/s in the scaled lock exchange
    (a Reynolds number 8 times the unscaled one's) moves the run from its second step on."""
    scene = load_scene("lock_exchange")
    real_water = {name: replace(m, viscosity=m.viscosity / K ** 1.5) for name, m in scene.materials.items()}
    scaled_but_real_water = replace(scene, materials=real_water)
    small = state_after(scene, 2, 1.0)[0]
    big = state_after(scaled_but_real_water, 2, K)[0]
    assert not np.array_equal(small, big)


def test_every_unit_in_the_schema_has_a_rule():
    from taichi_dem_mps.scene_reference import tables
    units = {key.unit for table in tables() for key in table.keys}
    assert units <= set(POWERS) | UNSCALED, units - set(POWERS) - UNSCALED


def test_a_scale_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="positive"):
        scaled_scene(load_scene("dam_break"), 0.0)
