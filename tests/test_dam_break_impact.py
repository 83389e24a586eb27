"""The violent dam break against a wall (scenes/dam_break_impact.toml) against Buchner's (2002)
measurement at probe P1, at l0 = 0.02 m (H / 30) on one thread: the surge reaches the far wall
within 5 % of the time the experiment's P1 rises. What the probe reads after that is measured,
not asserted (docs/validation.md): at this spacing the pressure of the run-up's first, thin
layer reads far below the experiment's."""

import json
import math

import numpy as np
import pytest

from taichi_dem_mps import scene as scene_cli
from taichi_dem_mps.config import ConfigError, load_scene
from taichi_dem_mps.references import IMPACT_LEVEL, buchner_p1, first_rise


@pytest.fixture(scope="module")
def impact_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("impact") / "run"
    assert scene_cli.main(["dam_break_impact", "--l0", "0.02", "--threads", "1", "--no-video", "--quiet",
                           "--out", str(out)]) == 0
    return out, json.loads((out / "summary.json").read_text())


def test_the_experiments_impact_time_is_read_from_its_series():
    """Buchner's P1 crosses a tenth of rho g H between its samples at t* = 2.4726 (0.0767) and
    2.4915 (0.1535): interpolated, 2.4784."""
    t, p = buchner_p1()
    assert len(t) == 98 and np.all(np.diff(t) > 0)
    expected = 2.47263 + (IMPACT_LEVEL - 0.07666) / (0.15352 - 0.07666) * (2.49148 - 2.47263)
    assert math.isclose(first_rise(t, p, IMPACT_LEVEL), expected, rel_tol=1e-12)
    assert first_rise(t, p, 2.0) is None


def test_the_surge_reaches_the_far_wall_when_the_experiment_does(impact_run):
    out, summary = impact_run
    impact = summary["impact"]
    assert abs(impact["arrival_relative_error"]) < 0.05, impact
    assert impact["experiment_impact_t_star"] == pytest.approx(2.4784, abs=1e-4)
    assert (out / "impact.png").stat().st_size > 10_000 and (out / "probes.csv").is_file()
    # the wall is dry until the surge arrives: no load at all before t* = 2
    forces = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    early = forces[:, 0] * math.sqrt(9.81 / 0.6) < 2.0
    assert early.any() and np.all(forces[early, 1:] == 0.0)


def test_impact_names_a_probe_and_a_force_of_the_scene(tmp_path):
    text = open(load_scene("dam_break_impact").source).read()
    for old, new, needle in (('probe = "P1"', 'probe = "P9"', "output.impact.probe: 'P9' is not one of"),
                             ('force = "far_wall"', 'force = "wall"', "output.impact.force: 'wall' is not one of")):
        path = tmp_path / "scene.toml"
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ConfigError, match=needle):
            load_scene(path)


def test_the_benchs_noise_is_the_scatter_about_a_moving_mean():
    """bench pressure's noise (pressure_bench.moving_mean_noise): a slow swing reads none of
    itself, white noise of sd s reads s (less its share in each 10 ms window's mean)."""
    from taichi_dem_mps.pressure_bench import moving_mean_noise
    t = np.arange(0.0, 2.0, 1e-3)
    slow = 100.0 * np.sin(2 * np.pi * t)  # a 1 s period against a 10 ms window
    assert moving_mean_noise(t, slow) < 0.01 * 100.0
    white = np.random.default_rng(0).normal(0.0, 5.0, t.size)
    window = 11  # samples within +/- 5 ms
    assert moving_mean_noise(t, slow + white) == pytest.approx(5.0 * math.sqrt(1 - 1 / window), rel=0.05)
