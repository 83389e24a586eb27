"""Stability at the extremes (issue 6, SPEC 9): each case ends in a clear outcome, a step that
adapts or a refusal that names the limit, never NaN or silent garbage; and the solver is assembled
from what the scene contains."""

import dataclasses
import math

import numpy as np
import pytest

from taichi_dem_mps.config import SCENES_DIR, ConfigError, load_scene, scene_from_dict
from taichi_dem_mps.dem import DEMStepError
from taichi_dem_mps.failures import SimulationFailure
from taichi_dem_mps.diagnostics import recorders_for
from taichi_dem_mps.packing import packing_key, settling_scene
from taichi_dem_mps.particles import SEDIMENT, WATER
from taichi_dem_mps.solver import Simulation, StepLimitError

MPS_STAGES = {"predict", "neighbour_search", "collision", "number_density", "pressure_solve",
              "pressure_correction", "wall_guard"}


def stages_after_steps(scene, steps=2):
    return set(simulation_after_steps(scene, steps).profile.stages)


def simulation_after_steps(scene, steps=2):
    sim = Simulation(scene)
    for _ in range(steps):
        sim.step()
    return sim


def test_dam_break_runs_mps_stages_only():
    sim = simulation_after_steps(load_scene("dam_break"))
    assert set(sim.profile.stages) == MPS_STAGES
    assert sim.bodies is None and sim.dem is None  # not even built


def test_sediment_fluid_runs_no_dem_or_rigid_body_stage():
    stages = stages_after_steps(load_scene("sediment_fluid"))
    assert "dem_contacts" not in stages and "rigid_projection" not in stages
    assert MPS_STAGES <= stages


def test_cobbles_run_the_rigid_body_and_dem_stages():
    assert {"rigid_projection", "dem_contacts"} <= stages_after_steps(load_scene("cobbles"))


def two_layer_tank(heavy_density=2650.0, heavy_viscosity=1e-4, **solver):
    """0.3 m tank: 0.05 m of a heavy fluid under 0.1 m of water, the balanced preset."""
    return {
        "name": "layers", "duration": 0.3, "preset": "balanced",
        "solver": {"l0": 0.01, **solver},
        "materials": {"water": {"density": 1000.0, "viscosity": 1e-6},
                      "heavy": {"density": heavy_density, "viscosity": heavy_viscosity, "phase": "sediment"}},
        "walls": [{"polygon": [[-0.1, -0.1], [0.4, -0.1], [0.4, 0.3], [0.3, 0.3], [0.3, 0.0],
                               [0.0, 0.0], [0.0, 0.3], [-0.1, 0.3]]}],
        "fluids": [{"material": "heavy", "box": [[0.0, 0.0], [0.3, 0.05]]},
                   {"material": "water", "box": [[0.0, 0.05], [0.3, 0.15]]}],
        "output": {"bottom_pressure": {"x": [0.1, 0.2], "depth": 0.15}},
    }


def run_checked(scene, t_end):
    sim = Simulation(scene)
    sim.advance_to(t_end)
    snap = sim.particles.snapshot()
    assert np.isfinite(snap["x"]).all() and np.isfinite(snap["v"]).all() and np.isfinite(snap["p"]).all()
    return sim, snap


@pytest.mark.parametrize("ratio", [1.0, 10.0])
def test_density_ratio_extremes_stay_layered_and_at_rest(ratio):
    """Both run stably, layered and at rest. The bottom pressure is within 3 % of the layers'
    weight at ratio 1 (and 2.65: tests/test_stratified.py); at ratio 10 it reads +6 % (6252
    against 5886 Pa), measured and reported, not asserted: wall-wall pairs in the pressure
    equation take the lightest fluid's density."""
    sim = Simulation(scene_from_dict(two_layer_tank(heavy_density=1000.0 * ratio)))
    bottom = {r.name: r for r in recorders_for(sim)}["bottom_pressure"]
    samples = []
    while sim.t < 0.3 - 1e-9:
        sim.advance_to(sim.t + 0.01)
        if sim.t > 0.2:
            samples.append(bottom.sample(sim.t, sim.particles.snapshot())[1])
    snap = sim.particles.snapshot()
    assert np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all()
    if ratio == 1.0:
        assert abs(np.mean(samples) - bottom.hydrostatic) / bottom.hydrostatic < 0.03
    heavy = snap["x"][sim.layout.kind == SEDIMENT, 1]
    assert heavy.max() < 0.05 + 0.01  # still under the water, to a spacing
    moving = np.isin(sim.layout.kind, (WATER, SEDIMENT))
    assert math.sqrt((snap["v"][moving] ** 2).sum(axis=1).mean()) < 0.02


def test_a_step_past_the_viscous_limit_is_shortened_to_it():
    # nu = 0.1 m^2/s: the explicit limit lambda / (8 nu), 0.3 ms here, is below the 1 ms step
    sim, snap = run_checked(scene_from_dict(two_layer_tank(heavy_viscosity=0.1)), 0.02)
    limit, why = sim.step_limit(0.0)
    assert "viscous" in why and limit < 1e-3
    assert sim.dt_max <= limit * (1 + 1e-12) and sim.reduced_steps == sim.steps


def test_a_pair_closing_head_on_gets_a_step_that_closes_half_its_distance():
    """Two neighbouring water particles l0 apart closing at 4 m/s each: 0.4 of the Courant
    limit each at 1 ms, but together they would close 0.8 l0 in the step. The next step is
    shortened so that they close by at most courant_limit (0.5) of their distance."""
    scene = load_scene("still_water")
    sim = Simulation(scene)
    sim.step()  # lists and pair geometry of the lattice at rest
    x = sim.particles.x.to_numpy()
    water = np.flatnonzero(sim.layout.kind == WATER)
    a = water[np.argmin(np.linalg.norm(x[water] - [0.3, 0.15], axis=1))]
    b = water[np.argmin(np.linalg.norm(x[water] - (x[a] + [scene.solver.l0, 0.0]), axis=1))]
    r = x[b, 0] - x[a, 0]
    v = sim.particles.v.to_numpy()
    v[a], v[b] = [4.0, 0.0], [-4.0, 0.0]
    sim.particles.v.from_numpy(v)
    sim.mps.correct_by_pressure_gradient(sim.dt)
    rate = sim.mps.close_rate[None]
    # 8 m/s over r; the first step at rest moved the pair by ~1e-6 m off the row
    assert abs(rate - 8.0 / r) < 1e-6 * rate
    limit, why = sim.step_limit(sim.mps.u_max[None], rate)
    assert "closing pair" in why and abs(limit - 0.5 / rate) < 1e-15
    assert abs(sim.step() - 0.5 / rate) < 1e-12 and sim.reduced_steps == 1


@pytest.mark.parametrize("l0, dt, source, warned", [(0.01, 5e-5, "density", True), (0.01, 1e-4, "density", True),
                                                     (0.01, 2e-4, "density", False), (0.01, 5e-5, "mixed", False),
                                                     (0.02, 2e-4, "density", True), (0.005, 1e-4, "density", False)])
def test_a_step_too_short_for_the_density_source_is_warned_of(l0, dt, source, warned):
    """Below solver.shortest_density_step(l0) the density source stirs still water
    (tests/test_still_water.py): the run says so, names the knob that holds it, and records it
    in summary.json. The run goes on: the paper preset's step is 5e-5 s."""
    scene = load_scene("still_water")
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, l0=l0, dt=dt, pressure_source=source))
    warnings = Simulation(scene).warnings
    assert bool(warnings) == warned
    if warned:
        assert "solver.dt" in warnings[0] and 'pressure_source = "mixed"' in warnings[0]


def test_a_step_past_the_viscous_limit_is_refused_when_it_may_not_adapt():
    scene = scene_from_dict(two_layer_tank(heavy_viscosity=0.1, adapt_dt=False))
    with pytest.raises(StepLimitError, match="explicit viscous limit"):
        Simulation(scene).step()


@pytest.mark.parametrize("mu", [1e-6, 10.0])
def test_sediment_viscosity_extremes_run_layered(mu):
    """1e-6 and 10 Pa s (kinematic mu / 2650): both inside the explicit limit at 1 ms."""
    sim, snap = run_checked(scene_from_dict(two_layer_tank(heavy_viscosity=mu / 2650.0)), 0.2)
    assert snap["x"][sim.layout.kind == SEDIMENT, 1].max() < 0.06


def test_dem_stiffness_too_high_for_the_substeps_is_refused_with_the_count_needed():
    data = load_scene("drop_test")
    scene = scene_from_dict({
        "name": "stiff", "duration": 0.01, "solver": {"l0": 0.01, "dt": 1e-3},
        "materials": {"stone": {"density": 2650.0, "viscosity": 1e-6, "phase": "sediment"}},
        "walls": [{"polygon": [list(p) for p in data.walls[0].polygon]}],
        "bodies": [{"material": "stone", "particles": 12, "centre": [0.2, 0.02]}],
        "dem": {"k_n": 1e10, "substeps": 10},
    })
    with pytest.raises(DEMStepError, match=r"use substeps >= \d+"):
        Simulation(scene).step()


def test_blocks_placed_on_top_of_each_other_are_refused():
    data = two_layer_tank()
    data["fluids"][1]["box"] = [[0.0, 0.02], [0.3, 0.15]]  # overlaps the heavy layer
    with pytest.raises(ConfigError, match=r"fluids\[1\]: overlaps fluids\[0\]"):
        Simulation(scene_from_dict(data))


def test_a_scene_with_no_water_runs():
    data = two_layer_tank()
    data["fluids"] = data["fluids"][:1]
    sim, snap = run_checked(scene_from_dict(data), 0.1)
    assert not (sim.layout.kind == WATER).any()


def test_a_single_particle_falls_freely_and_lands():
    data = two_layer_tank()
    data["fluids"] = [{"material": "water", "box": [[0.14, 0.2], [0.15, 0.21]]}]
    sim = Simulation(scene_from_dict(data))
    assert (sim.layout.kind == WATER).sum() == 1
    i = int(np.flatnonzero(sim.layout.kind == WATER)[0])
    sim.advance_to(0.1)
    y = sim.particles.x.to_numpy()[i, 1]
    assert y == pytest.approx(0.205 - 0.5 * 9.81 * 0.1 ** 2, abs=2e-3)  # a free fall (1 ms steps)
    sim.advance_to(0.5)
    snap = sim.particles.snapshot()
    assert np.isfinite(snap["x"]).all() and 0.0 < snap["x"][i, 1] < 0.02  # on the floor, not through it


@pytest.mark.parametrize("preset", ["fast", "balanced", "paper"])
def test_presets_set_the_knobs_and_a_knob_set_alone_wins(preset, tmp_path):
    scene = load_scene("cobbles", preset)
    assert scene.preset == preset
    assert scene.solver.dt == {"fast": 1.5e-3, "balanced": 1e-3, "paper": 5e-5}[preset]
    assert scene.dem.substeps == {"fast": 40, "balanced": 100, "paper": 100}[preset]
    path = tmp_path / "mine.toml"
    path.write_text(f'preset = "{preset}"\nname = "mine"\nduration = 0.1\n[solver]\ndt = 3e-4\n'
                    '[materials.water]\ndensity = 1000.0\nviscosity = 1e-6\n'
                    '[[walls]]\nbox = [[-0.1, -0.1], [0.4, 0.0]]\n')
    mine = load_scene(path)
    assert mine.solver.dt == 3e-4 and mine.dem.substeps == scene.dem.substeps


def test_a_pile_settles_with_its_presets_source_whatever_the_run_uses(tmp_path):
    """A landslide run on the mixed source at a short step still starts from the pile the
    balanced knobs settle (packing.preset), as fine's and the presets' runs do."""
    path = tmp_path / "mixed.toml"
    path.write_text(f'base = "{(SCENES_DIR / "sediment_fluid").as_posix()}"\npreset = "balanced"\n'
                    '[solver]\ndt = 1e-4\npressure_source = "mixed"\nrelaxation = 0.01\n')
    mixed, balanced = load_scene(path), load_scene("sediment_fluid", "balanced")
    assert mixed.solver.pressure_source == "mixed"
    assert settling_scene(mixed).solver == settling_scene(balanced).solver
    assert packing_key(mixed) == packing_key(balanced)


def test_an_unknown_preset_is_refused():
    with pytest.raises(ConfigError, match="preset: must be one of paper, balanced, fast"):
        scene_from_dict({**two_layer_tank(), "preset": "quick"})


@pytest.mark.slow
def test_still_water_stays_at_rest_for_60_s_at_the_fast_preset():
    scene = load_scene("still_water", "fast")
    sim = Simulation(scene)
    bottom = {r.name: r for r in recorders_for(sim)}["bottom_pressure"]
    water = sim.layout.kind == WATER
    # The bottom row's mean pressure is noisy at this preset: 3.5 % RMS from sample to sample,
    # uncorrelated 0.05 s apart. Its mean over 1 s scattered by 0.7 % (down to -2.9 %, and -3.65 %
    # in one CI run) about -0.9 %; over 10 s, between -1.45 % and -0.63 % (2 threads, 60 s run).
    # So the mean is taken over the last 10 s.
    samples = []
    while sim.t < 60.0 - 1e-9:
        sim.advance_to(sim.t + (1.0 if sim.t < 50.0 - 1e-9 else 0.05))
        if sim.t > 50.0:
            samples.append(bottom.sample(sim.t, sim.particles.snapshot())[1])
    snap = sim.particles.snapshot()
    x = snap["x"][water]
    assert np.isfinite(snap["x"]).all()
    assert (x[:, 0] > 0).all() and (x[:, 0] < 0.6).all() and (x[:, 1] > 0).all() and (x[:, 1] < 0.35).all()
    rho_g_h = 1000.0 * 9.81 * 0.3
    assert abs(np.mean(samples) - rho_g_h) / rho_g_h < 0.03
    assert math.sqrt((snap["v"][water] ** 2).sum(axis=1).mean()) < 0.01  # at rest


def landing_cobbles(dt, max_correction_shift=None):
    """Three cobbles of 48 particles at l0 = 0.005 m settling 3.5, 6.5 and 9.5 cm onto the floor
    of a tank of still water."""
    stone = {"density": 2650.0, "viscosity": 1e-6, "phase": "sediment"}
    solver = {"l0": 0.005, "dt": dt}
    if max_correction_shift is not None:
        solver["max_correction_shift"] = max_correction_shift
    return scene_from_dict({
        "name": "landing", "duration": 0.5,
        "solver": solver,
        "materials": {"water": {"density": 1000.0, "viscosity": 1e-6}, "stone": stone},
        "walls": [{"polygon": [[-0.05, -0.05], [0.35, -0.05], [0.35, 0.3], [0.3, 0.3], [0.3, 0.0],
                               [0.0, 0.0], [0.0, 0.3], [-0.05, 0.3]]}],
        "fluids": [{"material": "water", "box": [[0.0, 0.0], [0.3, 0.25]]}],
        "bodies": [{"material": "stone", "particles": 48, "centre": [x, y]}
                   for x, y in ((0.05, 0.06), (0.15, 0.09), (0.25, 0.12))],
    })


@pytest.mark.parametrize("dt", [5e-4, 1e-3])
def test_cobbles_landing_in_water_at_a_fine_spacing(dt):
    """Water pressed under a landing cobble slides between two members of its bottom row, into the
    clast: the correction limiter (solver.max_correction_shift) lets it out without a blow-up."""
    sim = Simulation(landing_cobbles(dt))
    sim.advance_to(0.5)
    snap = sim.particles.snapshot()
    # within 1.5 l0 of the floor (members on it stand 0.5 l0 up)
    for b in range(3):
        assert snap["x"][snap["body"] == b][:, 1].min() < 0.0075, f"cobble {b} has come down to the floor"
    assert sim.mps.capped[None] > 0, "the limiter was needed here"
    # rare: 7 and 13 of the 2.8 M and 1.4 M fluid particle-steps; at 1.5 ms, a step long for this
    # spacing, 374 of 0.9 M (4e-4) and the limiter does a shorter step's work
    assert sim.mps.capped[None] < 1e-4 * sim.steps * sim.counts()["water"]


def test_cobbles_landing_blow_up_without_the_correction_limiter():
    """Without the limiter the same landing is shot out of the tank: at 0.31 s a water particle
    squeezed into the last cobble's bottom row asks to move 1.8 l0 in a step and leaves at 911 m/s."""
    sim = Simulation(landing_cobbles(5e-4, max_correction_shift=0.0))
    with pytest.raises(SimulationFailure, match="exceeds solver.max_speed"):
        sim.advance_to(0.5)
    assert sim.t < 0.32
