"""Runs that survive faults: checkpoints that continue bit for bit, SIGTERM that leaves readable
outputs and a checkpoint, a resume equal to the uninterrupted run, and failures that keep the
last good checkpoint."""

import csv
import re
import signal
import subprocess
import sys
import time

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from conftest import scene_dict, write_scene
from taichi_dem_mps import outputs
from taichi_dem_mps import scene as cli
from taichi_dem_mps.checkpoint import Checkpoint, describe, newest, save
from taichi_dem_mps.config import load_scene
from taichi_dem_mps.solver import Simulation


def collapse_scene(tmp_path, **output):
    """A 0.2 m x 0.3 m water column collapsing in the 0.4 m box at l0 = 0.02 m (~200 particles)."""
    data = scene_dict(l0=0.02, dt=2e-3)
    data["name"] = "collapse"
    data["duration"] = 0.4
    data["fluids"][0]["box"] = [[0.0, 0.0], [0.2, 0.3]]
    data["output"] = {"interval": 0.005, "front": {"origin": 0.0, "column_width": 0.2}, **output}
    return write_scene(tmp_path / "collapse.toml", data)


def cli_command(scene, out, *extra):
    return [sys.executable, "-m", "taichi_dem_mps.scene", str(scene), "--out", str(out),
            "--threads", "1", "--fps", "20", "--quiet", *extra]


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def mp4_frames(path):
    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        return sum(1 for _ in reader)
    finally:
        reader.close()


def test_sigterm_leaves_readable_outputs_and_resume_equals_the_uninterrupted_run(tmp_path):
    scene = collapse_scene(tmp_path, checkpoint_interval=0.05)
    ref, out = tmp_path / "ref", tmp_path / "out"
    subprocess.run(cli_command(scene, ref), check=True, capture_output=True, timeout=300)

    proc = subprocess.Popen(cli_command(scene, out), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    partial = outputs.partial_folder(out)
    deadline = time.monotonic() + 120
    while newest(partial / outputs.CHECKPOINTS) is None and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted by SIGTERM" in err and "--resume" in err and "Traceback" not in err
    assert not out.exists()
    stopped_at = Checkpoint(newest(partial / outputs.CHECKPOINTS)).t
    assert 0.05 <= stopped_at < 0.4
    for name in ("front", "energy"):
        rows = read_csv(partial / f"{name}.csv")
        assert len(rows) > 2 and 0 <= stopped_at - float(rows[-1][0]) < 0.005 + 2e-3, "sampled to the stop"
    assert mp4_frames(partial / "collapse.mp4") >= 2
    assert Image.open(partial / "collapse.gif").n_frames >= 1

    proc = subprocess.run(cli_command(scene, out, "--resume"), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert not partial.exists() and not (out / outputs.CHECKPOINTS).exists()
    for name in ("front", "energy"):
        assert (out / f"{name}.csv").read_text() == (ref / f"{name}.csv").read_text(), name
    assert mp4_frames(out / "collapse.mp4") == mp4_frames(ref / "collapse.mp4")


def test_checkpoint_carries_bodies_and_contact_history_bit_for_bit(tmp_path):
    """Drop test: checkpoint during the first impact (contacts listed, tangential springs
    loaded), then continue both the running simulation and one rebuilt from the checkpoint."""
    scene = load_scene("drop_test").with_solver(dt=2e-3)
    description = describe(scene, {})
    sim = Simulation(scene, threads=1)
    sim.advance_to(0.143)
    # the floor is a drawn wall: its contacts are segment contacts (dem.py)
    assert sim.dem.seg_near.to_numpy().sum() > 0 and np.abs(sim.dem.seg_spring.to_numpy()).max() > 0, \
        "the clast is in contact"
    path = save(tmp_path, sim, description, {}, {})
    sim.advance_to(0.2)

    again = Simulation(scene, threads=1)
    ckpt = Checkpoint(path)
    ckpt.check_matches(description)
    ckpt.restore(again)
    again.advance_to(0.2)
    a, b = sim.particles.snapshot(), again.particles.snapshot()
    assert sim.steps == again.steps and sim.t == again.t
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["v"], b["v"]) and np.array_equal(a["p"], b["p"])
    assert np.array_equal(sim.bodies.omega.to_numpy(), again.bodies.omega.to_numpy())
    assert np.array_equal(sim.dem.spring_s.to_numpy(), again.dem.spring_s.to_numpy())


def open_tank_scene(tmp_path, **solver):
    """The collapse with the right-hand wall missing: the water runs off the floor's end."""
    data = scene_dict(l0=0.02, dt=2e-3, **solver)
    data["duration"] = 0.5
    data["walls"] = [{"polygon": [[-0.1, -0.1], [0.5, -0.1], [0.5, 0.0], [0.0, 0.0], [0.0, 0.5],
                                  [-0.1, 0.5]]}]
    data["fluids"][0]["box"] = [[0.0, 0.0], [0.2, 0.3]]
    data["output"] = {"interval": 0.01, "checkpoint_interval": 0.05}
    return write_scene(tmp_path / "open.toml", data)


FAILURES = {
    "escape": ({}, r"particles left the tank \[-0.1, 0.5\] x"),
    "speed": ({"max_speed": 1.5}, "exceeds solver.max_speed = 1.5 m/s"),
}


@pytest.mark.parametrize("case", sorted(FAILURES))
def test_failure_reports_and_keeps_the_last_good_checkpoint(case, tmp_path, capsys):
    solver, needle = FAILURES[case]
    path = open_tank_scene(tmp_path, **solver)
    out = tmp_path / "out"
    assert cli.main([str(path), "--out", str(out), "--threads", "1", "--no-video", "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "simulation stopped: step" in err and "worst: #" in err and "Likely cause" in err
    assert re.search(needle, err), err
    assert "last good checkpoint" in err and not out.exists()

    saved = newest(outputs.partial_folder(out) / outputs.CHECKPOINTS)
    sim = Simulation(load_scene(path), threads=1)
    Checkpoint(saved).restore(sim)
    snap = sim.particles.snapshot()
    assert 0.05 <= sim.t < 0.5 and sim.steps > 0
    assert np.isfinite(snap["x"]).all() and np.abs(snap["v"]).max() > 0
    sim.step()  # a restored state steps on

    # the unfinished run is not silently replaced, and a resume of other settings is refused
    assert cli.main([str(path), "--out", str(out), "--no-video", "--quiet"]) == 2
    assert "holds an unfinished run" in capsys.readouterr().err
    assert cli.main([str(path), "--out", str(out), "--no-video", "--quiet", "--dt", "1e-3", "--resume"]) == 2
    assert "solver.dt: 0.002 in the checkpoint, 0.001 now" in capsys.readouterr().err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_the_pile_settles_stops_cleanly_and_caches_nothing(tmp_path, signum):
    """Ctrl-C or kill during the packing run (before the first step): one line, exit 128 +
    signal, no traceback, no result or partial folder, and no half-settled pile in the cache."""
    out, cache = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, "-m", "taichi_dem_mps.scene", "cobbles", "--out", str(out),
                             "--cache", str(cache), "--threads", "1", "--no-video", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = outputs.partial_folder(out)
    deadline = time.monotonic() + 120
    while not partial.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(2.0)  # into the packing run: its 2 s of settling take far longer than this
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, err
    assert f"interrupted by {signal.Signals(signum).name} before the run began" in err
    assert "Traceback" not in err
    assert not out.exists() and not partial.exists()
    assert not list(cache.glob("*.npz"))


def test_progress_reaches_a_log_as_plain_lines_and_quiet_silences_it(tmp_path):
    """With stderr not a terminal (a log, CI, a batch job) a run still says where it is: a line
    at every tenth of the run (or every 30 s), none rewritten in place."""
    scene = collapse_scene(tmp_path)
    for quiet in (False, True):
        cmd = [c for c in cli_command(scene, tmp_path / f"out{quiet}", "--no-video") if quiet or c != "--quiet"]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        lines = [line for line in proc.stderr.splitlines() if line.startswith("t = ")]
        if quiet:
            assert lines == []
        else:
            assert "\r" not in proc.stderr
            assert 10 <= len(lines) <= 11, proc.stderr
            assert lines[-1].startswith("t =   0.40") and "ETA" in lines[-1]
