"""Hostile conditions around a run (issue 22): too little memory, a full disk, Ctrl-C in every
command, a backend asked for by --arch auto, and a run recovered after a kill. Each gives one
clear line, its exit code, no traceback, and leaves on disk what it says it leaves."""

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from conftest import scene_dict, write_scene
from taichi_dem_mps import cli, memory
from taichi_dem_mps import scene as scene_cli
from taichi_dem_mps.checkpoint import array_shape, stage_fields
from taichi_dem_mps.config import SCENES_DIR, load_scene, read_scene_data, tank_bounds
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
    """dam_break at l0 = 2e-4 m (3.2 M particles, 18.5 GB by the estimate) with 16 GB
    available: refused before Taichi starts, naming the estimate, the limit, --l0 and a spacing
    that fits; the spacing named does fit."""
    monkeypatch.setattr(memory, "available_bytes", lambda: 16e9)
    code = scene_cli.main(["dam_break", "--l0", "2e-4", "--duration", "0.01", "--no-video"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: solver.l0 = 0.0002 m"), err
    assert "18.5 GB" in err and "16.0 GB available" in err and "--l0" in err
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
    """As a user types it, on this machine's own memory: dam_break at 1.5e-4 m (32.6 GB by the
    estimate; the project's machines have 24 GB) and at 2e-5 m (3 TB). Exit 2 within 5 s, one
    line, no traceback, no output folder and no lock left; the process stayed small (it never
    built the lattice: peak RSS under 0.5 GB)."""
    assert machine_refuses("dam_break", float(l0)), "this machine holds the run: the test needs one that does not"
    out = tmp_path / "run"
    t0 = time.perf_counter()
    # a wrapper whose only child is the run: its children's peak RSS is the run's (kB)
    wrapper = ("import resource, subprocess, sys; code = subprocess.run(sys.argv[1:]).returncode; "
               "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(code)")
    proc = subprocess.run([sys.executable, "-c", wrapper, *SCENE, "dam_break", "--l0", l0,
                           "--duration", "0.01", "--no-video", "--out", str(out)],
                          capture_output=True, text=True, timeout=60)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 2, proc.stderr
    assert elapsed < 5.0
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "GB of memory" in lines[0] and "GB available" in lines[0] and "--l0" in lines[0]
    assert "Traceback" not in proc.stderr and "[Taichi]" not in proc.stderr + proc.stdout
    assert list(tmp_path.iterdir()) == []
    assert int(proc.stdout.split()[-1]) < 500_000  # kB


def interrupt(cmd, tmp_path, ready, signum=signal.SIGINT, timeout=120):
    """Start ``cmd``, wait until ``ready(stdout_text, pid)`` holds (or the process ends), send
    ``signum`` and return (exit code, stdout, stderr)."""
    out_path, err_path = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with open(out_path, "w") as out, open(err_path, "w") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True)
        deadline = time.monotonic() + timeout
        while proc.poll() is None and not ready(out_path.read_text(), proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, f"it ended before the signal: {err_path.read_text()[-2000:]}"
        proc.send_signal(signum)
        proc.wait(timeout=120)
    return proc.returncode, out_path.read_text(), err_path.read_text()


def assert_clean_stop(code, err, signum, *words):
    assert code == 128 + signum, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    line = [line for line in err.splitlines() if f"interrupted by {signal.Signals(signum).name}" in line]
    assert line, err
    for word in words:
        assert word in line[-1], (word, line[-1])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_bench_stops_on_a_signal_with_one_line(tmp_path, signum):
    """bench mps, its first spacing's figures printed and the second running."""
    code, out, err = interrupt([sys.executable, "-m", "taichi_dem_mps.bench", "mps", "--l0", "0.02", "0.005",
                                "--duration", "30", "--threads", "1"], tmp_path,
                               ready=lambda out, _: len(out.splitlines()) >= 3, signum=signum)
    assert_clean_stop(code, err, signum, "the same command")


def test_ensemble_stops_on_ctrl_c_while_its_cluster_starts(tmp_path):
    """Ctrl-C as soon as the ensemble's Dask cluster has its first worker process (a signal
    during Python's own start-up and imports, before main, is not covered), before any
    member has finished. Nothing of a member is left as finished, and no worker outlives it."""
    out = tmp_path / "ens"
    workers = []

    def cluster_started(_, pid):
        workers[:] = children(pid)
        return bool(workers)
    code, _, err = interrupt([sys.executable, "-m", "taichi_dem_mps.ensemble", "sediment_fluid", "--piles", "2",
                              "--l0", "0.02", "--duration", "0.05", "--out", str(out), "--cache",
                              str(tmp_path / "cache")], tmp_path, ready=cluster_started)
    assert_clean_stop(code, err, signal.SIGINT, "the same command runs the rest")
    assert not list(out.glob("members/*/summary.json"))
    time.sleep(2)  # a worker's nanny may take a moment after its parent
    assert not [w for w in workers if Path(f"/proc/{w}").exists()], workers


def test_compare_stops_on_ctrl_c_while_its_runs_run(tmp_path):
    """compare's four landslides, stopped once its first run's log has begun."""
    renders = tmp_path / "renders"
    code, _, err = interrupt([sys.executable, "-m", "taichi_dem_mps.compare", "--renders", str(renders),
                              "--duration", "0.2", "--threads", "1", "--workers", "1"], tmp_path,
                             ready=lambda *_: any(renders.glob("compare/logs/*.log")))
    assert_clean_stop(code, err, signal.SIGINT, "finished runs are kept", "the same command")
    assert not list(renders.glob("*/summary.json"))


def children(pid):
    return [int(c) for path in Path(f"/proc/{pid}/task").glob("*/children") for c in path.read_text().split()]


def test_a_signal_while_the_results_are_written_waits_for_them(tmp_path, monkeypatch, capsys):
    """SIGINT as a finished run writes its results: the writing ends, the folder is published
    whole, and the run says so with exit 130 (in-process: the signal is sent from inside
    SceneRun.write)."""
    scene = write_scene(tmp_path / "box.toml", {**scene_dict(l0=0.02, dt=2e-3), "duration": 0.02})
    write = scene_cli.SceneRun.write

    def write_under_a_signal(self):
        os.kill(os.getpid(), signal.SIGINT)
        return write(self)
    monkeypatch.setattr(scene_cli.SceneRun, "write", write_under_a_signal)
    out = tmp_path / "run"
    code = scene_cli.main([str(scene), "--out", str(out), "--no-video", "--quiet"])
    err = capsys.readouterr().err
    assert code == 130, err
    assert f"interrupted by SIGINT as the results were written; they are complete in {out}" in err
    assert (out / "summary.json").is_file() and (out / "energy.csv").is_file()
    assert not list(tmp_path.glob(".run.*"))


def test_arch_auto_records_the_backend_it_got(tmp_path):
    """--arch auto with every GPU hidden (CUDA_VISIBLE_DEVICES empty, the Vulkan loader given
    no driver, so this holds on any machine): it runs, on the CPU, and summary.json says
    "cpu" while its flags keep what was asked."""
    out = tmp_path / "out"
    nowhere = "/nonexistent/icd.json"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "VK_ICD_FILENAMES": nowhere, "VK_DRIVER_FILES": nowhere}
    proc = subprocess.run([*SCENE, "dam_break", "--arch", "auto", "--l0", "0.02", "--duration", "0.01",
                           "--no-video", "--quiet", "--out", str(out)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["arch"] == "cpu" and summary["flags"]["arch"] == "auto"


def test_arch_auto_passes_over_a_software_vulkan():
    """lavapipe (a Vulkan device of type CPU, this project's machines' only one) is not a GPU
    to --arch auto; on a machine with no GPU, auto starts on the CPU."""
    from taichi_dem_mps import runtime, vulkan
    types = vulkan.vulkan_device_types()
    assert vulkan.vulkan_gpu_count() == sum(t != vulkan.VK_PHYSICAL_DEVICE_TYPE_CPU for t in types)
    runtime.init("auto")
    got = ti.lang.impl.current_cfg().arch
    assert runtime.started_on() == {ti.cuda: "cuda", ti.vulkan: "vulkan"}.get(got, "cpu")
    if vulkan.vulkan_gpu_count() == 0:
        assert runtime.started_on() != "vulkan"


def full_disk_at(monkeypatch, cls, method, suffix, path_of=lambda self, args: args[0]):
    """Make ``cls.method`` write a few bytes of a file whose name ends in ``suffix`` (the file
    ``path_of(self, args)`` names) and then fail as a full disk does (OSError ENOSPC). The disk is not really filled: a small tmpfs
    would need root (mount), which these tests do not have, so the error is injected at the
    writer, where a real one arises."""
    real = getattr(cls, method)

    def failing(self, *args, **kwargs):
        target = str(path_of(self, args))
        if target.endswith(suffix):
            with open(target, "wb") as fh:
                fh.write(b"GIF8")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), target)
        return real(self, *args, **kwargs)
    monkeypatch.setattr(cls, method, failing)


def small_run(tmp_path, *extra):
    scene = write_scene(tmp_path / "box.toml", {**scene_dict(l0=0.02, dt=2e-3), "duration": 0.06})
    out = tmp_path / "run"
    return [str(scene), "--out", str(out), "--quiet", "--threads", "1", "--checkpoint-every", "0.02",
            "--fps", "50", *extra], out


def assert_stopped_by_a_full_disk(code, err, out, name):
    work = out.parent / f".{out.name}.partial"
    assert code == 3, err
    lines = err.strip().splitlines()
    assert lines[0].startswith(f"could not write {name}: No space left on device (the disk is full)"), err
    assert f"partial outputs in {work}" in lines[0] and "resume" in lines[0]
    assert lines[1].startswith("resume with:") and len(lines) == 2, err
    assert "Traceback" not in err
    assert not out.exists()
    left = [p for p in work.rglob("*") if p.is_file()]
    assert (work / "energy.csv").is_file()
    assert not [p.name for p in left if p.stat().st_size == 0 or ".writing" in p.name], left
    assert not (work / name).exists()


def test_a_full_disk_as_the_gif_is_written_is_one_line_exit_3_and_no_gif(tmp_path, monkeypatch, capsys):
    """The issue's case: PIL fills the disk writing the GIF (at the run's end). Exit 3, one
    line naming the file, the reason and the partial folder, then the resume command; the
    series are written, no GIF (empty, truncated or temporary) is left, nothing is published."""
    from PIL import Image
    full_disk_at(monkeypatch, Image.Image, "save", ".gif")
    argv, out = small_run(tmp_path)
    code = scene_cli.main(argv)
    assert_stopped_by_a_full_disk(code, capsys.readouterr().err, out, "box.gif")


def test_a_full_disk_as_summary_json_is_written_keeps_the_run_and_resume_finishes_it(tmp_path, monkeypatch, capsys):
    """summary.json cannot be written: the same one line and exit 3, no summary.json left
    half-written; once there is room, the command it names finishes the run."""
    full_disk_at(monkeypatch, Path, "write_text", "summary.writing.json", path_of=lambda self, args: self)
    argv, out = small_run(tmp_path, "--no-video")
    code = scene_cli.main(argv)
    assert_stopped_by_a_full_disk(code, capsys.readouterr().err, out, "summary.json")
    monkeypatch.undo()
    assert scene_cli.main([*argv, "--resume"]) == 0
    assert json.loads((out / "summary.json").read_text())["simulated_time_s"] >= 0.06 - 1e-9


def on_a_terminal(cmd):
    """Run ``cmd`` with its stderr on a pseudo-terminal, as a person's shell has it; returns
    (exit code, what the terminal showed)."""
    import fcntl
    import pty
    import struct
    import termios
    main_fd, term_fd = pty.openpty()
    fcntl.ioctl(term_fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))  # a window's rows, columns
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=term_fd)
    os.close(term_fd)
    shown = b""
    while True:
        try:
            chunk = os.read(main_fd, 65536)
        except OSError:  # EIO: the process closed the terminal's last end
            break
        if not chunk:
            break
        shown += chunk
    os.close(main_fd)
    return proc.wait(timeout=300), shown.decode(errors="replace")


@pytest.mark.parametrize("quiet", [False, True])
def test_on_a_terminal_the_run_and_its_packing_show_a_progress_bar(tmp_path, quiet):
    """A run with a packing to compute, its stderr a terminal: a tqdm bar for the packing and
    one for the run (each with its rate; the packing's with its RMS speed), no plain log lines;
    --quiet shows neither."""
    cmd = [*SCENE, "sediment_fluid", "--l0", "0.02", "--duration", "0.1", "--no-video", "--threads", "1",
           "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "run"), *(["--quiet"] if quiet else [])]
    code, shown = on_a_terminal(cmd)
    assert code == 0, shown
    bars = [line for line in shown.replace("\r", "\n").splitlines() if "%|" in line]
    if quiet:
        assert bars == [] and "packing" not in shown, shown
        return
    assert any(line.startswith("packing:") and "RMS speed" in line and "steps/s" in line for line in bars), shown
    assert any("100%|" in line and "t = 0.100 / 0.100 s" in line and "steps/s" in line for line in bars), shown
    assert "ETA" not in shown  # the log's plain lines are for logs


def collapse(tmp_path):
    """A 0.2 m x 0.3 m water column collapsing in the 0.4 m box at l0 = 0.02 m, 0.4 s, with its
    front recorded (as tests/test_checkpoint.py's)."""
    data = scene_dict(l0=0.02, dt=2e-3)
    data.update(name="collapse", duration=0.4)
    data["fluids"][0]["box"] = [[0.0, 0.0], [0.2, 0.3]]
    data["output"] = {"interval": 0.005, "front": {"origin": 0.0, "column_width": 0.2}}
    return write_scene(tmp_path / "collapse.toml", data)


def collapse_command(scene, out, *extra):
    return [*SCENE, str(scene), "--out", str(out), "--threads", "1", "--no-video", "--quiet",
            "--checkpoint-every", "0.05", *extra]


def wait_for_checkpoint(proc, work, at_least=1):
    deadline = time.monotonic() + 120
    while len(list(work.glob("checkpoints/*.npz"))) < at_least and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it was killed"


def test_recover_after_sigkill_writes_partial_results_and_the_run_still_resumes(tmp_path):
    """SIGKILL once a checkpoint is on disk (nothing can be said then: the next command
    says how to get the results out); --recover DIR writes the CSVs and a summary.json marked
    partial, ending at the checkpoint's time, into the unfinished run's folder; --resume then
    finishes the run, its CSVs those of an uninterrupted run, byte for byte."""
    scene = collapse(tmp_path)
    whole = tmp_path / "whole"
    assert subprocess.run(collapse_command(scene, whole), capture_output=True, timeout=300).returncode == 0
    out = tmp_path / "killed"
    work = tmp_path / ".killed.partial"
    proc = subprocess.Popen(collapse_command(scene, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for_checkpoint(proc, work, at_least=2)
    proc.kill()
    proc.wait()

    again = subprocess.run(collapse_command(scene, out), capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and f"--recover {work}" in again.stderr, again.stderr
    assert "taking over" in again.stderr  # the dead run's lock

    rec = subprocess.run([*SCENE, "--recover", str(work)], capture_output=True, text=True, timeout=300)
    assert rec.returncode == 0, rec.stderr
    assert "Traceback" not in rec.stderr
    assert "marked partial" in rec.stdout and "resume with:" in rec.stdout
    summary = json.loads((work / "summary.json").read_text())
    newest = sorted(work.glob("checkpoints/*.npz"))[-1]
    assert summary["partial"]["recovered_from"] == str(newest)
    t_end = summary["simulated_time_s"]
    assert 0.05 - 1e-9 <= t_end < 0.4 and summary["partial"]["duration_s"] == 0.4
    rows = (work / "front.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) <= t_end + 1e-9
    whole_rows = (whole / "front.csv").read_text().splitlines()
    assert rows == whole_rows[:len(rows)]  # the recovered part is the uninterrupted run's
    assert not out.exists()

    resumed = subprocess.run(collapse_command(scene, out, "--resume"), capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    for name in ("front.csv", "energy.csv"):
        assert (out / name).read_bytes() == (whole / name).read_bytes(), name
    assert json.loads((out / "summary.json").read_text())["partial"] is False


@pytest.mark.parametrize("argv, needle", [
    (["--recover"], "expected one argument"),
    (["dam_break", "--recover", "x"], "--recover DIR: give nothing else"),
    (["--recover", "nowhere"], "holds no checkpoint"),
])
def test_recover_refuses_what_it_cannot_do_in_one_line(tmp_path, argv, needle):
    proc = subprocess.run([*SCENE, *argv], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def dam_break_at(l0=0.0025, **solver):
    return load_scene("dam_break").with_solver(l0=l0, **solver)


def state_of(sim):
    snap = sim.particles.snapshot()
    return {"x": snap["x"], "v": snap["v"], "p": snap["p"], "t": sim.t, "steps": sim.steps,
            "iterations": sim.pressure_iterations}


def assert_same_state(a, b):
    for key in ("x", "v", "p"):
        assert np.array_equal(a[key], b[key]), key
    assert (a["t"], a["steps"], a["iterations"]) == (b["t"], b["steps"], b["iterations"])


def test_a_pressure_solve_split_into_one_iteration_launches_is_the_whole_solve_bit_for_bit(monkeypatch):
    """The dam break at l0 = 0.0025 m (24,192 particles), 5 steps: each solve in one launch
    (25 iterations a launch here, more than a solve takes) and each in launches of a single
    iteration give the same particles to the last bit."""
    from taichi_dem_mps import pressure, runtime
    whole = Simulation(dam_break_at())
    assert whole.pressure.iterations_per_launch() > 20
    whole.advance_to(0.005)
    expected = state_of(whole)
    runtime.reset()
    monkeypatch.setattr(pressure, "ENTRIES_PER_LAUNCH", 1)
    split = Simulation(dam_break_at())
    assert split.pressure.iterations_per_launch() == 1
    split.advance_to(0.005)
    assert_same_state(state_of(split), expected)


def test_a_stop_inside_a_pressure_solve_is_checkpointed_half_done_and_resumed_bit_for_bit(monkeypatch, tmp_path):
    """One iteration a launch; a stop asked for after the 3rd launch of the third step's solve
    raises SolveStopped with that step half done. Its checkpoint, restored into a new
    simulation, finishes the step and the run: the same particles as a run never stopped."""
    from taichi_dem_mps import pressure, runtime
    from taichi_dem_mps.checkpoint import Checkpoint, describe, save
    from taichi_dem_mps.interrupts import SolveStopped
    whole = Simulation(dam_break_at())
    whole.advance_to(0.005)
    expected = state_of(whole)
    runtime.reset()
    monkeypatch.setattr(pressure, "ENTRIES_PER_LAUNCH", 1)
    scene = dam_break_at()
    sim = Simulation(scene)
    sim.advance_to(0.002)
    launches = []
    real = sim.pressure.solve_in_one_kernel

    def counted(*args):
        launches.append(args)
        return real(*args)
    sim.pressure.solve_in_one_kernel = counted
    with pytest.raises(SolveStopped):
        sim.advance_to(0.005, stop=lambda: len(launches) >= 3)
    assert sim.steps == 2 and sim.pressure.stopped_inside
    description = describe(scene, {})
    path = save(tmp_path, sim, description, {}, {})
    runtime.reset()
    resumed = Simulation(scene)
    Checkpoint(path).restore(resumed)
    assert resumed.pressure.stopped_inside
    resumed.advance_to(0.005)
    assert_same_state(state_of(resumed), expected)


def test_sigint_stops_the_dam_break_at_l0_0_0025_within_2_s(tmp_path):
    """The dam break at l0 = 0.0025 m (24,192 particles, a step of some 0.1-0.3 s here, most of
    it the pressure solve, split into launches of 25 iterations). SIGINT a tenth of the way
    in: within 2 s of the signal the run has stopped stepping and is writing its checkpoint
    (the file appears; writing it, fsync and all, and Taichi's exit come after), and it exits
    130 with no traceback. A checkpoint every 0.05 s has loaded the kernels that copy the
    fields out before the signal, as in any run that keeps checkpoints."""
    out = tmp_path / "run"
    checkpoints = tmp_path / ".run.partial" / "checkpoints"
    proc = subprocess.Popen([*SCENE, "dam_break", "--l0", "0.0025", "--out", str(out), "--threads", "1",
                             "--no-video", "--checkpoint-every", "0.05"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()  # the first progress line: a tenth of the run is done
    assert line.startswith("t = "), line
    before = {p.name for p in checkpoints.iterdir()}
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    while not {p.name.removesuffix(".tmp") for p in checkpoints.iterdir()} - before and time.monotonic() - sent < 30:
        time.sleep(0.005)
    heard = time.monotonic() - sent
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted by SIGINT at step" in err and "Traceback" not in err, err
    assert heard < 2.0, heard


@pytest.mark.slow
def test_soak_runs_killed_at_random_moments_end_as_the_uninterrupted_run(tmp_path):
    """20 runs of the collapsing column (0.4 s, a checkpoint every 0.05 s), each killed once at
    a random moment of its life (SIGTERM or SIGKILL, seed 22), from its start-up to its end;
    then, by what it left: a SIGKILLed run with a checkpoint is recovered (--recover) and
    resumed, a SIGTERMed one resumed, one with no checkpoint yet run afresh (--force). Every
    run ends, and its CSVs are the uninterrupted run's to the byte."""
    import random
    rng = random.Random(22)
    scene = collapse(tmp_path)
    whole = tmp_path / "whole"
    t0 = time.monotonic()
    assert subprocess.run(collapse_command(scene, whole), capture_output=True, timeout=300).returncode == 0
    life = time.monotonic() - t0
    expected = {name: (whole / name).read_bytes() for name in ("front.csv", "energy.csv")}
    ways = []
    for k in range(20):
        out = tmp_path / f"run{k}"
        work = tmp_path / f".run{k}.partial"
        signum = rng.choice([signal.SIGTERM, signal.SIGKILL])
        proc = subprocess.Popen(collapse_command(scene, out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(rng.uniform(0.0, life))
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
        assert b"Traceback" not in err, err.decode()
        if out.exists():
            way = "finished before the signal"
        elif list(work.glob("checkpoints/*.npz")):
            if signum == signal.SIGKILL:
                rec = subprocess.run([*SCENE, "--recover", str(work)], capture_output=True, text=True, timeout=300)
                assert rec.returncode == 0, rec.stderr
            again = subprocess.run(collapse_command(scene, out, "--resume"), capture_output=True, text=True,
                                   timeout=300)
            assert again.returncode == 0, again.stderr
            way = f"{signal.Signals(signum).name}, resumed"
        else:
            again = subprocess.run(collapse_command(scene, out, "--force"), capture_output=True, text=True,
                                   timeout=300)
            assert again.returncode == 0, again.stderr
            way = f"{signal.Signals(signum).name} before a checkpoint, run again"
        ways.append(way)
        for name, content in expected.items():
            assert (out / name).read_bytes() == content, (k, way, name)
    assert sum("resumed" in w for w in ways) >= 5, ways  # the seed kills most runs mid-way
