"""The dry granular collapse (scenes/granular_collapse.toml, a = 1.94 as settled) against the
quasi-2-D law of Lajeunesse et al. (2005), and the pieces it is built of: a scene without fluid
runs no pressure stage, the loosened fill, the deposit's edge and the laws."""

import json

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.diagnostics import deposit_edge
from taichi_dem_mps.geometry import build_layout
from taichi_dem_mps.packing import fill_units, loosened_fill
from taichi_dem_mps.references import collapse_law, stop_time
from taichi_dem_mps.scene import main
from taichi_dem_mps.solver import Simulation


@pytest.fixture(scope="module")
def collapse(tmp_path_factory):
    out = tmp_path_factory.mktemp("collapse") / "granular_collapse"
    assert main(["granular_collapse", "--out", str(out), "--no-video", "--quiet",
                 "--cache", str(out.parent / "cache")]) == 0
    return json.loads((out / "summary.json").read_text())


def test_collapse_runout_within_30_percent_of_the_law(collapse):
    c = collapse["collapse"]
    assert 1.5 < c["aspect_ratio"] < 3.0, "the shipped column is a = 2 or so once settled"
    assert c["stopped"], f"the deposit still moved at the end (stop time {c['stop_time_s']} s)"
    assert abs(c["runout_ratio"] - 1.0) <= 0.30, c
    assert c["final_height_over_H0"] < 1.0, "a column of a = 2 loses its top"


def test_a_dry_scene_runs_no_fluid_stages(collapse):
    stages = collapse["stage_profile"]
    assert "dem_contacts" in stages and "rigid_projection" in stages
    for fluid_stage in ("number_density", "pressure_solve", "pressure_correction", "collision", "wall_guard"):
        assert fluid_stage not in stages


def test_which_scenes_hold_a_fluid():
    dry = load_scene("granular_collapse")
    assert not Simulation.fluid_in(build_layout(dry, packing=True), dry.dem)
    assert not Simulation.fluid_in(build_layout(load_scene("drop_test")), load_scene("drop_test").dem)
    settling = load_scene("settling")
    assert Simulation.fluid_in(build_layout(settling), settling.dem)
    # the same grains without DEM contacts are a sediment fluid, which takes pressure
    from dataclasses import replace
    fluid = replace(dry, dem=replace(dry.dem, sediment_contacts=False))
    assert Simulation.fluid_in(build_layout(fluid, packing=True), fluid.dem)


def test_loosened_fill_keeps_shapes_apart_and_repeats():
    scene = load_scene("granular_collapse")
    l0 = scene.solver.l0
    drawn = build_layout(scene, packing=True)
    units = fill_units(drawn)
    first = loosened_fill(build_layout(scene, packing=True), 1.5, 0, l0)
    again = loosened_fill(build_layout(scene, packing=True), 1.5, 0, l0)
    np.testing.assert_array_equal(first.x, again.x)
    fill = first.fill >= 0
    x = first.x[fill]
    gaps = np.linalg.norm(x[:, None] - x[None], axis=2) + np.eye(len(x)) * 1e9
    body = first.body[fill]
    apart = (body[:, None] != body[None]) | (body[:, None] < 0)
    assert gaps[apart].min() >= l0 * (1 - 1e-9), "no two discs of different units overlap"
    for unit in units:  # each unit moved as a whole
        shift = first.x[unit] - drawn.x[unit]
        assert np.allclose(shift, shift[0])
    corner = drawn.x[fill].min(axis=0)
    sideways = [(first.x[u] - drawn.x[u])[0, 0] - 0.5 * (drawn.x[u, 0].mean() - corner[0]) for u in units]
    assert np.abs(sideways).max() <= 0.5 * l0 + 1e-12
    assert np.mean(np.abs(sideways) > 1e-9) > 0.5, "most units shifted sideways"
    assert x[:, 0].max() <= drawn.x[fill, 0].min() + 1.5 * np.ptp(drawn.x[fill, 0]) + 1e-9
    assert np.array_equal(loosened_fill(build_layout(scene, packing=True), 1.0, 0, l0).x, drawn.x)


def test_deposit_edge_and_stop_time():
    assert deposit_edge([0.0, 0.01, 0.02, 0.2], 0.03) == 0.02
    assert deposit_edge([0.0, 0.02, 0.04], 0.03) == 0.04
    t = np.arange(6.0)
    assert stop_time(t, [0.0, 1.0, 2.0, 2.9, 3.0, 3.0], 0.2) == 3.0


def test_collapse_laws():
    assert collapse_law("runout", 1.0) == pytest.approx(1.2)
    assert collapse_law("runout", 8.0) == pytest.approx(1.9 * 4.0, rel=1e-6)
    assert collapse_law("stop_time", 2.0) == 3.0
    with pytest.raises(ValueError):
        collapse_law("runout", 0.0)


def test_collapse_bench_piles_are_other_realisations_of_the_same_column():
    """bench collapse --seeds: each pile is the same column (particles, tank, duration) packed
    from another seed, and the piles' mean runout ratio carries its Student t interval."""
    from taichi_dem_mps.collapse_bench import collapse_scene, ratio_over_piles
    from taichi_dem_mps.packing import packing_key
    first, other = collapse_scene(2.0, 0.2), collapse_scene(2.0, 0.2, seed=3)
    assert (first.packing.seed, other.packing.seed) == (0, 3)
    assert first.fills == other.fills and first.walls == other.walls and first.duration == other.duration
    assert packing_key(first) != packing_key(other), "another seed is another cached pile"
    # mean 1.2, sd sqrt(0.02 / 3) = 0.0816, t(0.975, 3) = 3.182: half-width 3.182 * 0.0816 / 2 = 0.130
    line = ratio_over_piles([1.1, 1.2, 1.3, 1.2])
    assert line == "runout / law 1.200 [1.070, 1.330] over 4 piles (sd 0.082)"


@pytest.mark.parametrize("columns", [(4.0,), (4.0, 8.0)])
def test_collapse_bench_fits_the_exponent_across_columns_only(monkeypatch, capsys, columns):
    """Piles of one column differ in a by hundredths, so their slope in log-log is noise (one
    column's four piles once read -0.81): the exponent needs two columns."""
    from types import SimpleNamespace
    from taichi_dem_mps import collapse_bench
    runs = iter([(3.6, 5.2), (3.59, 5.04), (6.9, 8.42), (6.88, 8.6)])

    def scores(scene, cache):
        a, runout = next(runs)
        return {"aspect_ratio": a, "runout": runout, "runout_law": 1.0, "runout_ratio": 1.1,
                "final_height": 1.0, "final_height_over_H0": 1.0, "stop_time_s": 1.0,
                "stop_time_scaled": 1.0, "stopped": True}
    monkeypatch.setattr(collapse_bench, "run_collapse", scores)
    collapse_bench.bench_collapse(SimpleNamespace(continuum=False, mu_f=None, width=0.2, seeds=[0, 1],
                                                  a=list(columns), cache=None))
    fitted = [line for line in capsys.readouterr().out.splitlines() if "large-a exponent" in line]
    if len(columns) == 1:
        assert fitted == []
    else:
        exponent = np.polyfit(np.log([3.6, 3.59, 6.9, 6.88]), np.log([5.2, 5.04, 8.42, 8.6]), 1)[0]
        assert fitted and f"{exponent:.3f}" in fitted[0]
