"""The full-depth lock exchange (scenes/lock_exchange.toml, H = 0.1 m = 10 l0; and 20 l0 with
water's viscosity) against the non-Boussinesq two-layer theory of Lowe, Rottman & Linden
(2005), and the theory itself."""

import json

import pytest

from taichi_dem_mps.references import benjamin_front_speed, front_speed, lock_exchange_froude
from taichi_dem_mps.scene import main


def run(scene, tmp_path_factory, *flags):
    out = tmp_path_factory.mktemp(scene) / scene
    assert main([scene, "--out", str(out), "--no-video", "--quiet", *flags]) == 0
    return json.loads((out / "summary.json").read_text())["current"]


@pytest.fixture(scope="module")
def viscous(tmp_path_factory):
    return run("lock_exchange", tmp_path_factory)


@pytest.fixture(scope="module")
def watery(tmp_path_factory):
    return run("lock_exchange_water_viscosity", tmp_path_factory)


@pytest.fixture(scope="module")
def watery_20_deep(tmp_path_factory):
    """Water's viscosity, H = 20 l0 (l0 = 0.005 m): 9,600 fluid particles, about 25 s alone."""
    return run("lock_exchange_water_viscosity", tmp_path_factory, "--l0", "0.005")


def test_the_front_of_a_current_20_particles_deep_is_within_15_percent_of_the_theory(watery_20_deep, watery):
    assert abs(watery_20_deep["ratio"] - 1.0) <= 0.15, watery_20_deep
    # and nearer it than at 10 particles deep: the shortfall is the resolution's
    assert watery_20_deep["ratio"] > watery["ratio"]


def test_the_heavy_current_runs_near_the_theory(viscous, watery):
    for current in (viscous, watery):
        assert current["density_ratio"] == pytest.approx(1000 / 2650)
        assert 0.7 <= current["ratio"] <= 1.1, current
    assert watery["front_speed_m_s"] > viscous["front_speed_m_s"], "a less viscous current runs faster"


@pytest.mark.xfail(strict=True, reason="measured Fr/theory 0.81 (1e-4 m^2/s) and 0.83 (water's) at "
                   "H = 10 l0: the front slows past 3.5 H of travel; 0.92 at 20 l0 with water's viscosity "
                   "(docs/validation.md, lock exchange)")
def test_front_within_15_percent_of_the_theory(viscous, watery):
    for current in (viscous, watery):
        assert abs(current["ratio"] - 1.0) <= 0.15, current


def test_theory_limits_and_values():
    light, heavy = lock_exchange_froude(0.999)
    assert light == 0.5 and heavy == pytest.approx(0.5, abs=1e-3), "Boussinesq: both fronts at 1/2"
    # the heavy front outruns the light one more the larger the density contrast
    values = [lock_exchange_froude(g)[1] for g in (0.9, 0.75, 0.61, 1 / 2.65)]
    assert values == sorted(values)
    # the value docs/validation.md scores the scenes against: this implementation's own, pinned so
    # that a change to it shows; it is not checked against the paper's tables
    assert values[-1] == pytest.approx(0.843, abs=2e-3)
    # Benjamin's half-depth current: U^2 = g' H / 4
    assert benjamin_front_speed(0.5, 1.0, 4.0) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        lock_exchange_froude(1.0)


def test_front_speed_fit():
    t = [0.0, 0.1, 0.2, 0.3, 0.4]
    assert front_speed(t, [0.0, 0.05, 0.1, 0.15, 0.2], (0.04, 0.2)) == pytest.approx(0.5)
    assert front_speed(t, [0.0, 0.05, 0.1, 0.15, 0.2], (0.3, 0.4)) is None


def test_a_current_of_no_material_is_refused():
    from taichi_dem_mps.config import ConfigError, read_scene_data, resolve_scene_path, scene_from_dict
    data = read_scene_data(resolve_scene_path("lock_exchange"))
    data["output"]["current"]["material"] = "mud"
    with pytest.raises(ConfigError, match="output.current.material: 'mud' is not one of"):
        scene_from_dict(data)


def test_the_scaled_scene_keeps_the_reynolds_number_where_it_should():
    from taichi_dem_mps.lock_bench import lock_exchange_scene, reynolds
    shipped = lock_exchange_scene(0.1, 1e-4, rows=10)
    big = lock_exchange_scene(0.4, 8e-4, rows=10)
    assert big.solver.l0 == pytest.approx(4 * shipped.solver.l0)
    assert big.solver.dt == pytest.approx(2 * shipped.solver.dt)
    assert big.duration == pytest.approx(2 * shipped.duration)
    assert big.output.current.fit == pytest.approx([4 * f for f in shipped.output.current.fit])
    assert big.materials["water"].viscosity == shipped.materials["water"].viscosity
    # Re grows as H^(3/2) / nu: 4^(3/2) = 8 times the depth's share, 8 times the viscosity
    assert reynolds(big) == pytest.approx(reynolds(shipped))
    assert reynolds(shipped) == pytest.approx(659, abs=1)


@pytest.mark.parametrize("flags, named", [(["--depth", "-0.1"], "--depth"), (["--viscosity", "0"], "--viscosity"),
                                          (["--rows", "0"], "--rows"), (["--depth", "nan"], "--depth")])
def test_the_bench_refuses_a_depth_viscosity_or_rows_that_is_not_positive(capsys, flags, named):
    from taichi_dem_mps import bench
    with pytest.raises(SystemExit) as stop:
        bench.main(["lock-exchange", *flags])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert named in err and "must be" in err


def test_the_bench_prints_a_row_per_run(capsys):
    """The whole bench command on a coarse current (5 particles deep, about 2 s)."""
    from taichi_dem_mps import bench
    assert bench.main(["lock-exchange", "--rows", "5", "--viscosity", "1e-4"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.split()[:1] == ["0.1"]]
    assert len(rows) == 1, rows
    depth, l0, nu, re, speed, froude, theory, ratio, cpu = map(float, rows[0])
    assert (l0, nu, round(re)) == (0.02, 1e-4, 659)
    assert froude == pytest.approx(ratio * theory, rel=1e-3) and 0.3 < ratio < 1.2
