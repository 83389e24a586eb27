"""The solver's contracts: repeatable runs, and a time step that adapts to (or refuses) a broken
Courant limit. The stages assembled from what a scene holds: tests/test_extremes.py."""

import time

import numpy as np
import pytest

from taichi_dem_mps.config import SCENES_DIR, load_scene
from taichi_dem_mps.solver import Simulation, StageProfile, StepLimitError
from taichi_dem_mps.summary import steady_ms


def run_steps(n, threads):
    sim = Simulation(load_scene("dam_break"), threads=threads)
    for _ in range(n):
        sim.step()
    return sim.particles.snapshot()


def test_one_thread_is_bit_for_bit_repeatable():
    a = run_steps(60, threads=1)
    b = run_steps(60, threads=1)
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["p"], b["p"])
    assert np.abs(a["v"]).max() > 0.1, "the column has started to move"


def test_fixed_step_past_the_courant_limit_is_refused_when_adaptation_is_off():
    scene = load_scene("dam_break").with_solver(dt=5e-3, adapt_dt=False)
    sim = Simulation(scene)
    with pytest.raises(StepLimitError, match="Courant limit 0.5"):
        sim.advance_to(0.3)
    assert np.isfinite(sim.particles.snapshot()["x"]).all()


def test_fixed_step_past_the_courant_limit_is_shortened():
    scene = load_scene("dam_break").with_solver(dt=5e-3)
    sim = Simulation(scene)
    sim.advance_to(0.3)
    snap = sim.particles.snapshot()
    assert sim.reduced_steps > 0 and sim.dt_min < 5e-3
    speed = np.linalg.norm(snap["v"], axis=1).max()
    assert speed * sim.dt_min / scene.solver.l0 <= scene.solver.courant_limit * 1.5
    assert np.isfinite(snap["x"]).all() and np.isfinite(snap["p"]).all()


def test_blow_up_watch_names_step_time_and_particles():
    from taichi_dem_mps.solver import BlowUp
    sim = Simulation(load_scene("dam_break").with_solver(max_speed=0.5))
    with pytest.raises(BlowUp, match=r"step \d+, t = .* exceeds solver.max_speed = 0.5 m/s; worst: #\d+ \(water"):
        sim.advance_to(0.3)


def test_cli_reports_a_refused_step_without_traceback(tmp_path):
    import subprocess
    import sys
    scene = tmp_path / "scene.toml"
    text = open(load_scene("dam_break").source).read()
    scene.write_text(text.replace("dt = 1e-3  # s", "dt = 5e-3  # s\nadapt_dt = false"))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", str(scene), "--out", str(out),
                           "--no-video", "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert "Courant limit" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_cli_reports_a_blow_up_while_the_pile_settles_without_traceback(tmp_path):
    """A failure in the packing run (before the run's first step) is the same one-paragraph
    report, exit 3, and leaves no folder and no cached pile."""
    import subprocess
    import sys
    scene = tmp_path / "blowup.toml"
    scene.write_text(f'base = "{(SCENES_DIR / "cobbles").as_posix()}"\n[solver]\nmax_speed = 0.05\n')
    out, cache = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.run([sys.executable, "-m", "taichi_dem_mps.scene", str(scene), "--l0", "0.02", "--out", str(out),
                           "--cache", str(cache), "--no-video", "--quiet"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 3, proc.stderr
    assert "simulation stopped before the run began: step" in proc.stderr and "exceeds solver.max_speed" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.partial")) and not list(cache.glob("*.npz"))


def test_both_pressure_drivers_solve_the_same_system():
    """The CPU one-kernel solve (SSOR, Eisenstat form) and the GPU-style per-phase kernels
    (Jacobi) reach the same pressure at a tight tolerance."""
    sim = Simulation(load_scene("dam_break").with_solver(pressure_tolerance=1e-10))
    for _ in range(80):
        sim.step()
    ps = sim.pressure
    start = sim.particles.p.to_numpy()
    solutions = []
    for one_kernel in (True, False):
        sim.particles.p.from_numpy(start)
        ps.one_kernel = one_kernel
        ps.solve(sim.dt)
        solutions.append(sim.particles.p.to_numpy())
    scale = np.abs(solutions[0]).max()
    assert scale > 1000.0  # Pa: the column is loaded
    assert np.abs(solutions[0] - solutions[1]).max() < 1e-6 * scale


def test_stage_profile_keeps_the_compiling_first_call_apart():
    """A stage's first call carries its kernels' compiling; the steady cost leaves it out."""
    profile = StageProfile()
    delays = iter([0.05] + [0.0] * 9)
    for _ in range(10):
        profile.run("stage", lambda: time.sleep(next(delays)))
    entry = profile.as_dict()["stage"]
    assert entry["calls"] == 10 and entry["first_call_s"] >= 0.05
    assert entry["seconds"] - entry["first_call_s"] < 0.01, "the nine later calls sleep 0 s"
    assert float(steady_ms(entry).split()[0]) < 5.0  # ms a call, the 50 ms first call left out
    assert steady_ms({"calls": 1, "seconds": 0.05, "first_call_s": 0.05}) == ""
