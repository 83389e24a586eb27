"""Still water 0.3 m deep in a 0.6 m tank (scenes/still_water.toml, the "constraint" pressure
gradient): the issue's criteria over 3 s, from the lattice and from the settled water the scene
starts from.

From the lattice, met and asserted: the bottom pressure over the last second within 3 % of
rho g h; kinetic energy decaying; no particle leaving the tank; no particle more than 2 l0 below
the surface flagged free-surface after 0.5 s. Not met there: the largest drift stays below l0
(measured 1.66 l0 at 3 s on one thread, 2.45 l0 on all threads): the top rows slip
sideways into another arrangement in the first 1.5-3 s and then stay; an expected failure below.

The scene lets the water settle from the lattice for 3 s first (``packing.fluid_time``); from
that state all the criteria hold over the next 3 s, drift below l0 included (0.46 l0 on one
thread; 0.20 and 0.85 l0 in two runs on two threads),
and the water stays at rest.
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import recorders_for
from taichi_dem_mps.packing import packed_layout
from taichi_dem_mps.particles import WATER
from taichi_dem_mps.solver import Simulation, short_step_warning

RHO_G_H = 1000.0 * 9.81 * 0.3
AT_REST = 0.01  # m/s RMS: the bound of the 60 s still-water test (tests/test_extremes.py)


def run_for(scene, layout=None, duration=3.0):
    """Sampled every 10 ms: t, bottom pressure, kinetic energy, RMS speed, the RMS number-density
    error (n* - n0)/n0 of the water off the free surface; with the largest
    count of deep free-surface flags after 0.5 s, of escapes, and the final largest drift.
    One thread, so the run is the same every time: on two threads the float sums land in
    another order each run, and three runs of the settled start read the last second's bottom
    pressure at +0.4, -1.2 and -3.6 % (one thread: -1.4 %)."""
    sim = Simulation(scene, layout=layout, threads=1)
    recs = {r.name: r for r in recorders_for(sim)}
    water = sim.layout.kind == WATER
    x0 = sim.layout.x[water]
    top = x0[:, 1].max()
    l0 = scene.solver.l0
    rows, probes, forces = [], [], []
    deep_surface = escaped = 0
    finite = True
    k = 0
    while sim.t < duration - 1e-9:
        k += 1
        sim.advance_to(k * 0.01)
        snap = sim.particles.snapshot()
        finite &= bool(np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all())
        x, v = snap["x"][water], snap["v"][water]
        inside = snap["surface"][water] == 0
        n_error = (snap["n"][water][inside] - sim.constants.n0) / sim.constants.n0
        rows.append((sim.t, recs["bottom_pressure"].sample(sim.t, snap)[1],
                     recs["energy"].sample(sim.t, snap)[1], np.sqrt((v ** 2).sum(axis=1).mean()),
                     np.sqrt(np.mean(n_error ** 2))))
        if "probes" in recs:
            probes.append(recs["probes"].sample(sim.t, snap))
            forces.append(recs["forces"].sample(sim.t, snap))
        escaped = max(escaped, int(((x[:, 0] < 0) | (x[:, 0] > 0.6) | (x[:, 1] < 0)).sum()))
        if sim.t > 0.5:
            deep = (snap["surface"][water] == 1) & (x[:, 1] < top - 2 * l0)
            deep_surface = max(deep_surface, int(deep.sum()))
    drift = np.linalg.norm(snap["x"][water] - x0, axis=1).max() / l0
    return SimpleNamespace(rows=np.array(rows), deep_surface=deep_surface, escaped=escaped,
                           finite=finite, drift=drift, probes=np.array(probes), forces=np.array(forces),
                           recorders=recs, l0=l0)


@pytest.fixture(scope="module")
def lattice_run():
    scene = load_scene("still_water")
    return run_for(dataclasses.replace(scene, packing=dataclasses.replace(scene.packing, fluid_time=0.0)))


@pytest.fixture(scope="module")
def settled_layout(tmp_path_factory):
    scene = load_scene("still_water")
    assert scene.packing.fluid_time == 3.0
    return packed_layout(scene, tmp_path_factory.mktemp("cache"), threads=1).layout


@pytest.fixture(scope="module")
def settled_run(settled_layout):
    return run_for(load_scene("still_water"), settled_layout)


@pytest.fixture(params=["lattice", "settled"])
def start(request):
    return request.getfixturevalue(f"{request.param}_run")


def test_bottom_pressure_is_hydrostatic(start):
    assert start.finite
    rows = start.rows
    mean = rows[rows[:, 0] > 2.0, 1].mean()
    assert abs(mean - RHO_G_H) / RHO_G_H < 0.03, f"{mean:.0f} Pa against rho g h = {RHO_G_H:.0f} Pa"


def test_probes_and_floor_force_read_hydrostatic_pressure(settled_run):
    """scenes/still_water.toml's probes over the last second, within 2 % of hydrostatics: the
    point 0.1 m up against rho g (h - y), h = 0.3 m the water's depth by volume (each particle
    an l0 x l0 cell; measured 0.3 % low); the floor's wall row against rho g h, as the
    bottom-pressure test (measured 1.7 % low); the floor's force against rho g h times its
    length."""
    run = settled_run
    last = run.probes[:, 0] > 2.0
    header = run.recorders["probes"].header
    mid, floor = (run.probes[last, header.index(f"p_{name}")].mean() for name in ("mid_depth", "floor"))
    expected_mid = RHO_G_H * (0.3 - 0.1) / 0.3
    weight = RHO_G_H
    assert abs(mid - expected_mid) / expected_mid < 0.02, f"{mid:.0f} Pa against {expected_mid:.0f} Pa"
    assert abs(floor - weight) / weight < 0.02, f"{floor:.0f} Pa against {weight:.0f} Pa"
    fx, fy = run.forces[last, 1].mean(), run.forces[last, 2].mean()
    rows = len(run.recorders["forces"].walls[0][0])
    assert rows == 30 and fx == 0.0  # the floor's 30 wall particles from x = 0.15 to 0.45 m; no sideways push
    assert abs(-fy - weight * rows * run.l0) / (weight * rows * run.l0) < 0.02, f"{fy:.1f} N/m"


def test_nothing_escapes_and_no_surface_inside(start):
    assert start.escaped == 0
    assert start.deep_surface == 0


def test_kinetic_energy_decays_from_the_lattice(lattice_run):
    """Measured: a start-up peak of 0.055 J/m near 0.1 s, 0.0046 at 1 s, 0.0009 at 3 s (the
    minimum-pressure gradient grew to 0.96 J/m by 1 s)."""
    t, ke = lattice_run.rows[:, 0], lattice_run.rows[:, 2]
    peak = ke.max()
    second = [ke[(t > a) & (t <= a + 1.0)].mean() for a in (0.0, 1.0, 2.0)]
    assert second[0] > second[1] > second[2], f"mean KE per second: {second}"
    assert ke[-1] < 0.1 * peak, f"KE at 3 s {ke[-1]:.3g} J/m against peak {peak:.3g}"


@pytest.mark.xfail(strict=True, reason="from the lattice the top rows slip: max drift 1.66-2.45 l0 "
                   "at 3 s; target < l0 (met from the settled water, below)")
def test_particles_drift_less_than_l0_from_the_lattice(lattice_run):
    assert lattice_run.drift < 1.0, f"max drift {lattice_run.drift:.2f} l0"


def test_settled_water_drifts_less_than_l0(settled_run):
    """Measured 0.46 l0 over the 3 s on one thread."""
    assert settled_run.drift < 1.0, f"max drift {settled_run.drift:.2f} l0"


def test_settled_water_stays_at_rest(settled_run):
    """RMS speed 3.0-3.1 mm/s throughout (the jitter MPS particles keep at rest)."""
    speed = settled_run.rows[:, 3]
    assert speed.max() < AT_REST, f"RMS speed up to {speed.max():.4f} m/s"


# A step 20 times shorter than the scene's (the paper's dt), from the settled water, on each source
# of the pressure equation (config.SolverConfig.pressure_source).
SHORT_STEP = 5e-5  # s


def short_step_run(settled_layout, duration, **solver):
    scene = load_scene("still_water")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, dt=SHORT_STEP, **solver))
    return run_for(scene, settled_layout, duration)


def test_the_density_source_stirs_the_water_at_a_short_step(settled_layout):
    """What solver.short_step_warning tells a user: the density deviation's correction grows as
    l0/dt, and at 5e-5 s (l0/dt 200 m/s) the water is stirred at once. Measured 0.35 m/s RMS at 10 ms and
    0.29-0.44 m/s to 0.3 s, the bottom pressure swinging -100 to +23 %."""
    run = short_step_run(settled_layout, 0.05)
    assert run.rows[:, 3].min() > 10 * AT_REST, f"RMS speed from {run.rows[:, 3].min():.4f} m/s"


@pytest.fixture(scope="module")
def coarse_settled(tmp_path_factory):
    """The shipped still water at l0 = 0.02 m, settled as shipped (3 s at dt = 1 ms)."""
    scene = load_scene("still_water")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, l0=0.02))
    return scene, packed_layout(scene, tmp_path_factory.mktemp("coarse"), threads=1).layout


@pytest.mark.parametrize("dt, stirred", [(4e-4, False), (2e-4, True)])
def test_the_density_sources_shortest_step_scales_with_l0(coarse_settled, dt, stirred):
    """At l0 = 0.02 m the density source holds the settled water at 0.4 ms (l0/dt 50 m/s, as
    0.2 ms at l0 = 0.01 m) and stirs it at 0.2 ms (100 m/s, as 0.1 ms at 0.01 m), and the
    warning says so: solver.short_step_warning's limit is on l0/dt. Measured over the last
    0.1 s of 0.3 s (one thread): RMS speed 0.008-0.012 m/s at 0.4 ms, 0.22-0.24 m/s at 0.2 ms."""
    scene, layout = coarse_settled
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, dt=dt))
    assert bool(short_step_warning(scene.solver)) == stirred
    run = run_for(scene, layout, duration=0.3)
    speed = run.rows[run.rows[:, 0] > 0.2, 3]
    if stirred:
        assert speed.min() > 10 * AT_REST, f"RMS speed from {speed.min():.4f} m/s"
    else:
        assert speed.max() < 10 * AT_REST and run.escaped == 0, f"RMS speed up to {speed.max():.4f} m/s"


def test_the_mixed_source_holds_the_water_at_a_short_step(settled_layout):
    """The mixed source (Tanaka & Masunaga 2010) at relaxation 0.01: the start-up jolt of the
    new step (0.013 m/s at 10 ms) decays, and the issue's criteria hold. Measured over 0.3 s:
    RMS 0.0064 m/s at the end, bottom pressure +1.9 to +2.4 % over the last 0.1 s, largest drift
    0.75 l0."""
    run = short_step_run(settled_layout, 0.3, pressure_source="mixed", relaxation=0.01)
    assert run.finite and run.escaped == 0
    t, p, speed = run.rows[:, 0], run.rows[:, 1], run.rows[:, 3]
    last = t > 0.2
    assert speed[last].max() < AT_REST, f"RMS speed up to {speed[last].max():.4f} m/s"
    assert speed[-1] < speed[0], f"RMS speed {speed[0]:.4f} -> {speed[-1]:.4f} m/s"
    mean = p[last].mean()
    assert abs(mean - RHO_G_H) / RHO_G_H < 0.03, f"{mean:.0f} Pa against rho g h = {RHO_G_H:.0f} Pa"
    assert run.drift < 1.0, f"max drift {run.drift:.2f} l0"



@pytest.fixture(scope="module")
def coarse_short_step(coarse_settled):
    """The coarse settled water for 0.3 s at dt = 1e-4 s (l0/dt 200 m/s, the paper's ratio), on
    the density source and on hs_ecs: the RMS number-density error every 10 ms."""
    scene, layout = coarse_settled
    rows = {}
    for source in ("density", "hs_ecs"):
        solver = dataclasses.replace(scene.solver, dt=1e-4, pressure_source=source)
        rows[source] = run_for(dataclasses.replace(scene, solver=solver), layout, duration=0.3).rows[:, 4]
    return rows


def test_the_error_compensating_source_holds_the_number_density_closer_than_density(coarse_short_step):
    """hs_ecs (Khayyer & Gotoh 2011) where the density source stirs the water: the interior's RMS
    number-density error stays below the density source's. Measured over 0.3 s: 0.41-0.98 %
    against 1.5-1.7 %; hs alone reads the same to 0.01 % (the ECS terms weigh each error by the
    other, and both are small)."""
    ecs, density = coarse_short_step["hs_ecs"], coarse_short_step["density"]
    assert ecs.max() < density.min(), f"{ecs.max():.4f} against {density.min():.4f}"


@pytest.mark.xfail(strict=True, reason="measured: hs_ecs's error grows 0.41 -> 0.98 % in 0.3 s "
                                       "(+16 % over the last third); nothing in it restores n0")
def test_the_error_compensating_sources_number_density_error_stays_bounded(coarse_short_step):
    """The issue's property: the error stops growing (the last third's mean within 5 % of the
    middle third's)."""
    ecs = coarse_short_step["hs_ecs"]
    third = len(ecs) // 3
    assert ecs[2 * third:].mean() <= 1.05 * ecs[third:2 * third].mean()
