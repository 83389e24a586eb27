"""The interactive sandbox, run for real in a GGUI window on a virtual X display (Xvfb), driven
by tests/sandbox_driver.py through the same methods the window's events call. Each run is a
subprocess, so a GGUI crash fails a test instead of killing pytest."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from taichi_dem_mps.config import scene_from_dict
from taichi_dem_mps.diagnostics import WaveGauges
from taichi_dem_mps.particles import BODY, SEDIMENT, WATER
from taichi_dem_mps.render import KIND_COLORS
from taichi_dem_mps.reserve import Reserve, drop_clast
from taichi_dem_mps.sandbox import (COBBLE, EXIT_NO_WINDOW, GRAVEL, WINDOW_SIZE, Knobs, ViewMap,
                                    apply_knobs)
from taichi_dem_mps.solver import Simulation

from conftest import scene_dict

REPO = Path(__file__).resolve().parent.parent
DRIVER = Path(__file__).resolve().parent / "sandbox_driver.py"
IDLE = Path(__file__).resolve().parent / "sandbox_idle.py"


def sandbox(*args, env, cwd, timeout=180):
    """Run the sandbox in cwd (imgui writes its imgui.ini there)."""
    env = {**env, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "taichi_dem_mps.sandbox", *args], cwd=cwd,
                          env=env, capture_output=True, text=True, timeout=timeout)


def env_without_display():
    return {k: v for k, v in os.environ.items() if k != "DISPLAY"}


@pytest.fixture(scope="module")
def display():
    """A fresh Xvfb on a free display number (it reports the number it took on a pipe)."""
    if shutil.which("Xvfb") is None:
        pytest.fail("Xvfb is not installed: apt-get install xvfb (.ci/run does)")
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x1024x24",
                               "-nolisten", "tcp"], pass_fds=(write_fd,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    with os.fdopen(read_fd) as pipe:
        number = pipe.readline().strip()
    try:
        assert number.isdigit(), "Xvfb did not start"
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)


@pytest.fixture(scope="module")
def run(display, tmp_path_factory):
    out = tmp_path_factory.mktemp("sandbox")
    result = sandbox("dam_break", "--script", str(DRIVER), cwd=out,
                     env={**env_without_display(), "DISPLAY": display, "SANDBOX_OUT": str(out)})
    assert result.returncode == 0, result.stderr[-3000:]
    assert not (out / "imgui.ini").exists(), "the sandbox left imgui's imgui.ini in its working directory"
    return json.loads((out / "record.json").read_text()), out / "screenshot.png"


def test_it_plays_for_a_few_hundred_frames(run):
    record, _ = run
    assert record["frames"] >= 300
    start, played = record["start"], record["played"]
    assert start["t"] == 0 and start["playing"]
    assert played["steps"] == 60 * 2  # two steps a frame by default
    assert played["t"] > 0.1


def test_a_click_drops_a_clast_where_the_mouse_is(run):
    record, _ = run
    played, cobble, gravel = record["played"], record["cobble"], record["gravel"]
    assert (played["bodies"], cobble["bodies"], gravel["bodies"]) == (0, 1, 2)
    assert cobble["body_particles"] == COBBLE
    assert gravel["body_particles"] == COBBLE + GRAVEL
    assert gravel["removed"] == played["removed"] - COBBLE - GRAVEL
    assert gravel["water"] == played["water"]  # dropped in the air
    assert "x = 0.750, y = 0.550 m" in cobble["message"]
    assert record["panel_click"] == gravel  # a click on the panel drops nothing
    wall = record["wall_click"]
    assert "drop refused" in wall["message"] and wall["bodies"] == 2
    # the cobble falls: 40 frames of 2 ms under gravity, with no floor in reach yet
    x, y = record["fallen"]["cobble_com"]
    t_fall = record["fallen"]["t"] - cobble["t"]
    assert x == pytest.approx(0.75, abs=0.006)
    assert 0.55 - y == pytest.approx(0.5 * 9.81 * t_fall ** 2, rel=0.05, abs=0.006)


def test_pause_holds_time_and_step_takes_one_step(run):
    record, _ = run
    paused, still, stepped = record["paused"], record["still_paused"], record["stepped"]
    assert not paused["playing"]
    assert (still["t"], still["steps"]) == (paused["t"], paused["steps"])
    assert stepped["steps"] == still["steps"] + 1
    assert stepped["t"] == pytest.approx(still["t"] + stepped["dt"], rel=1e-12)
    assert record["played_with_knobs"]["steps"] == stepped["steps"] + 20 * 2


def test_knobs_reach_the_running_simulation_and_survive_reset(run):
    record, _ = run
    assert record["knobs"] == {"courant": 0.2, "substeps": 50, "tolerance": 1e-5, "mu_f": 0.3}
    assert record["knobs_after_reset"] == {"substeps": 50, "mu_f": 0.3}


def test_reset_and_scene_switch_rebuild_the_scene(run):
    record, _ = run
    start, reset, again = record["start"], record["reset"], record["played_after_reset"]
    assert (reset["t"], reset["steps"], reset["bodies"]) == (0, 0, 0)
    assert reset["water"] == start["water"] and reset["removed"] == start["removed"]
    assert again["steps"] == 30 * 2
    switched, later = record["switched"], record["switched_played"]
    assert switched["scene"] == "drop_test" and switched["t"] == 0
    assert (switched["water"], switched["bodies"], switched["body_particles"]) == (0, 1, COBBLE)
    assert later["steps"] == 130 * 2


def test_gauge_trace_is_the_wave_gauge_and_follows_the_surge(run):
    record, _ = run
    t, eta = np.array(record["trace"], dtype=float).T
    assert len(t) > 100 and np.all(np.diff(t) > 0)
    assert record["gauge_x"] == pytest.approx(0.5)
    # dam_break has no output.gauges: level 0, so eta is the surface's height above the floor.
    # At x = 0.5 m the floor is dry on the still lattice, until the surge front arrives (~0.3 s)
    assert t[0] == 0 and eta[0] == pytest.approx(0.0, abs=1e-3)
    assert 0.01 < eta[-1] < 0.5
    # the last sample is WaveGauges' reading of the state it was taken in, built by the driver
    assert (t[-1], eta[-1]) == pytest.approx(tuple(record["wave_gauge_now"]), abs=1e-12)


def test_screenshot_shows_the_window_with_water_in_it(run):
    _, path = run
    image = np.asarray(Image.open(path).convert("RGB"))
    assert image.shape == (WINDOW_SIZE[1], WINDOW_SIZE[0], 3)
    assert image.std() > 20  # not blank
    water = np.all(image == KIND_COLORS[WATER], axis=-1)
    assert water.sum() > 2000  # ~1250 water discs several pixels across


def test_without_a_display_it_says_how_to_get_one(tmp_path):
    result = sandbox("dam_break", env=env_without_display(), cwd=tmp_path, timeout=60)
    assert result.returncode == EXIT_NO_WINDOW
    assert "DISPLAY is not set" in result.stderr
    assert "xvfb-run -a python -m taichi_dem_mps.sandbox dam_break" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_with_a_dead_display_it_says_so(tmp_path):
    result = sandbox(env={**env_without_display(), "DISPLAY": ":4711"}, cwd=tmp_path, timeout=60)
    assert result.returncode == EXIT_NO_WINDOW
    assert "':4711' does not answer" in result.stderr and "xvfb-run" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_without_vulkan_it_says_how_to_get_it(display, tmp_path):
    nowhere = "/nonexistent/icd.json"  # the Vulkan loader finds no driver
    result = sandbox(env={**env_without_display(), "DISPLAY": display, "VK_ICD_FILENAMES": nowhere,
                          "VK_DRIVER_FILES": nowhere}, cwd=tmp_path, timeout=60)
    assert result.returncode == EXIT_NO_WINDOW
    assert "apt-get install mesa-vulkan-drivers" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_closes_the_playing_sandbox_with_one_line(display, tmp_path, signum):
    """Ctrl-C (or a kill) in the terminal the sandbox was started from: exit 128 + the signal,
    one line, no traceback, and imgui's file not left behind."""
    env = {**env_without_display(), "DISPLAY": display, "SANDBOX_OUT": str(tmp_path), "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "taichi_dem_mps.sandbox", "dam_break", "--script", str(IDLE)],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (tmp_path / "playing").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, proc.stderr.read()[-3000:]
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum, err
    assert f"interrupted by {signal.Signals(signum).name}; the sandbox closed" in err
    assert "Traceback" not in err
    assert not (tmp_path / "imgui.ini").exists()


def test_knobs_act_on_a_running_simulation():
    """No window needed: the knobs' effect on a simulation, sediment viscosity included (no
    shipped scene has sediment fluid yet)."""
    data = scene_dict()
    data["materials"]["mud"] = {"density": 2650.0, "viscosity": 1e-6, "phase": "sediment"}
    data["fluids"] = [{"material": "water", "box": [[0.0, 0.1], [0.4, 0.3]]},
                      {"material": "mud", "box": [[0.0, 0.0], [0.4, 0.1]]}]
    sim = Simulation(scene_from_dict(data), reserve=Reserve(bodies=1, particles=12))
    assert Knobs.of(sim) == Knobs(0.0, 100, 1e-4, 1e-6, 0.5)
    apply_knobs(sim, Knobs(courant=0.3, dem_substeps=20, pressure_tolerance=1e-6,
                           sediment_viscosity=1e-3, mu_f=0.1))
    assert (sim.scene.solver.courant, sim.pressure.tolerance) == (0.3, 1e-6)
    assert (sim.dem.substeps, sim.dem.mu_f) == (20, pytest.approx(0.1))
    kind, mu = sim.particles.kind.to_numpy(), sim.particles.mu.to_numpy()
    assert np.allclose(mu[kind == SEDIMENT], 2650.0 * 1e-3)
    assert np.allclose(mu[kind == WATER], 1000.0 * 1e-6)
    limit, why = sim.step_limit(0.0)
    assert why == "explicit viscous limit" and limit == pytest.approx(sim.constants.lam / (8 * 1e-3))
    sim.step()
    assert sim.dt[None] <= limit


def test_window_and_world_coordinates_round_trip():
    view = ViewMap.fit((-0.1, -0.1), (1.1, 0.8), (0.01, 0.30, 0.73, 0.99), WINDOW_SIZE)
    uv = view.to_window((0.75, 0.55))
    assert view.contains(uv) and np.allclose(view.to_world(uv), (0.75, 0.55))
    assert not view.contains((0.9, 0.5))  # the control panel
    corners = view.to_window([(-0.1, -0.1), (1.1, 0.8)])
    px = (corners[1] - corners[0]) * WINDOW_SIZE
    assert px[0] / px[1] == pytest.approx(1.2 / 0.9)  # the tank keeps its shape


def _box(gauges=None):
    """conftest's box tank, 0.3 m of still water, with a reserve for one cobble."""
    data = scene_dict()
    if gauges is not None:
        data["output"] = {"gauges": gauges}
    return Simulation(scene_from_dict(data), reserve=Reserve(bodies=1, particles=COBBLE))


def _eta(gauge, sim):
    return gauge.sample(sim.t, sim.particles.snapshot())[1]


def test_sandbox_gauge_reads_zero_on_the_still_lattice():
    """WaveGauges.at, as the sandbox places its gauge: the scene's level and width at any x."""
    sim = _box({"x": [0.3], "level": 0.3, "width": 0.06})
    gauge = WaveGauges.at(sim, 0.2)
    assert (gauge.x.tolist(), gauge.level, gauge.half) == ([0.2], 0.3, 0.03)
    assert _eta(gauge, sim) == pytest.approx(0.0, abs=1e-3)


def test_sandbox_gauge_without_scene_gauges_reads_the_surface_height():
    sim = _box()
    assert _eta(WaveGauges.at(sim, 0.2), sim) == pytest.approx(0.3, abs=1e-3)


def test_sandbox_gauge_counts_a_clast_dropped_while_it_runs():
    """Reserve particles are REMOVED at the build and a body after a drop: the gauge reads the
    kinds of each sample, so the cobble's cells over the gauge count as soon as it is dropped."""
    sim = _box({"x": [0.2], "level": 0.3})
    gauge = WaveGauges.at(sim, 0.2)
    before = _eta(gauge, sim)
    drop_clast(sim, COBBLE, (0.2, 0.36))  # in the air over the gauge: no water displaced
    snap = sim.particles.snapshot()
    members = snap["x"][snap["kind"] == BODY, 0]
    tent = np.clip(1.0 - np.abs(members - 0.2) / gauge.half, 0.0, None) / gauge.half
    assert _eta(gauge, sim) - before == pytest.approx(0.01 ** 2 * tent.sum(), rel=1e-9)
    assert tent.sum() > 0
