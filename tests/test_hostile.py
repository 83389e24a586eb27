"""Hostile conditions around a run (issue 22): too little memory, a full disk, Ctrl-C in every
command, a backend asked for by --arch auto, and a run recovered after a kill. Each gives one
clear line, its exit code, no traceback, and leaves on disk what it says it leaves."""

import subprocess
import sys
import time

import numpy as np
import pytest
import taichi as ti

from taichi_dem_mps import cli, memory
from taichi_dem_mps import scene as scene_cli
from taichi_dem_mps.checkpoint import array_shape, stage_fields
from taichi_dem_mps.config import ConfigError, load_scene, tank_bounds
from taichi_dem_mps.solver import Simulation

SCENE = [sys.executable, "-m", "taichi_dem_mps.scene"]


def estimate_at(name, l0):
    scene = load_scene(name).with_solver(l0=l0)
    return memory.estimate(scene, tank_bounds(scene))


@pytest.mark.parametrize("name, l0", [("dam_break", 0.005), ("still_water", 0.005),
                                      ("sediment_fluid_cobbles", 0.01), ("drop_test", 0.005)])
def test_memory_estimate_matches_the_fields_a_simulation_allocates(name, l0):
    """The estimate, told from the scene alone, against the bytes of every Taichi field a
    Simulation of it holds (the fields a checkpoint saves): particles within 10 %, fields
    within 10 % (the walls are counted along edges that face no fluid too: +9 % on the
    landslide tank at l0 = 0.01 m, -0.4 % to -4 % elsewhere)."""
    scene = load_scene(name).with_solver(l0=l0)
    sim = Simulation(scene)
    n = sim.particles.n_particles
    held = sum(int(np.prod(array_shape(f))) * (8 if f.dtype == ti.f64 else 4) for _, f in stage_fields(sim))
    need = memory.estimate(scene, tank_bounds(scene))
    assert abs(need.particles / n - 1) < 0.10, (need.particles, n)
    assert abs(need.fields / held - 1) < 0.10, (need.fields, held)


def test_a_run_too_big_for_the_memory_is_refused_in_a_line_naming_estimate_limit_and_l0(monkeypatch, capsys):
    """dam_break at l0 = 2e-4 m (3.2 M particles, 18.4 GB by the estimate) with 16 GB
    available: refused before Taichi starts, naming the estimate, the limit, --l0 and a spacing
    that fits; the spacing named does fit."""
    monkeypatch.setattr(memory, "available_bytes", lambda: 16e9)
    code = scene_cli.main(["dam_break", "--l0", "2e-4", "--duration", "0.01", "--no-video"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: solver.l0 = 0.0002 m"), err
    assert "18.4 GB" in err and "16.0 GB available" in err and "--l0" in err
    fits = float(err.split("--l0 (")[1].split(" m fits")[0])
    assert fits > 2e-4 and estimate_at("dam_break", fits).bytes <= 16e9


def test_a_run_over_half_the_memory_is_warned_and_goes_on(monkeypatch, capsys):
    """The same run with 30 GB available: a warning naming the estimate and the limit, and
    the flags are accepted (checked without running: scene_from_args allocates nothing)."""
    monkeypatch.setattr(memory, "available_bytes", lambda: 30e9)
    scene = cli.scene_from_args(cli.parse_args(["dam_break", "--l0", "2e-4"]))
    err = capsys.readouterr().err
    assert scene.solver.l0 == 2e-4
    assert err.startswith("warning: solver.l0 = 0.0002 m") and "more than half of the 30.0 GB" in err


def machine_refuses(name, l0):
    return estimate_at(name, l0).bytes > memory.available_bytes()


@pytest.mark.parametrize("l0", ["1.5e-4", "2e-5"])
def test_too_big_for_this_machine_is_refused_in_under_5_s_with_nothing_allocated(tmp_path, l0):
    """As a user types it, on this machine's own memory: dam_break at 1.5e-4 m (32.5 GB by the
    estimate; the project's machines have 24 GB) and at 2e-5 m (3 TB). Exit 2 within 5 s, one
    line, no traceback, no output folder and no lock left; the process stayed small (it never
    built the lattice: peak RSS under 0.5 GB, /usr/bin/time's figure)."""
    assert machine_refuses("dam_break", float(l0)), "this machine holds the run: the test needs one that does not"
    out = tmp_path / "run"
    t0 = time.perf_counter()
    rss = tmp_path.parent / f"{tmp_path.name}.rss"
    proc = subprocess.run(["/usr/bin/time", "-f", "%M", "-o", str(rss), *SCENE, "dam_break", "--l0", l0,
                           "--duration", "0.01", "--no-video", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 2, proc.stderr
    assert elapsed < 5.0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "GB of memory" in lines[0] and "GB available" in lines[0] and "--l0" in lines[0]
    assert "Traceback" not in proc.stderr and "[Taichi]" not in proc.stderr + proc.stdout
    assert list(tmp_path.iterdir()) == []
    assert int(rss.read_text().split()[-1]) < 500_000  # kB
