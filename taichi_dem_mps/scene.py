"""Run a scene: ``python -m taichi_dem_mps.scene NAME|PATH [options]``.

Build the simulation from the scene file, step it to the end, record its series at the output
interval, render frames sampled in simulated time, and write everything into the output
folder (default ``renders/NAME/``): summary.json, one CSV and plot per series, NAME.mp4/.gif.
Outputs are written to ``.NAME.partial/`` beside the target and moved into place at the end, so
a finished run is never half-written. A run that stops early (a failure, SIGINT or SIGTERM)
leaves that folder with its readable partial outputs and its checkpoints (``checkpoints/``),
from which ``--resume`` continues.
"""

import argparse
import contextlib
import csv
import json
import math
import os
import shlex
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .config import MAX_RECORDS, PRESETS, ConfigError, check_run_size, load_scene
from .failures import SimulationFailure
from .interrupts import Interrupted, StopOnSignal
from .vulkan import VulkanMissing

REPO_RENDERS = Path(__file__).resolve().parent.parent / "renders"
CHECKPOINTS = "checkpoints"  # subfolder of the partial folder
EXIT_NO_VULKAN = 4  # --renderer ggui without a Vulkan device (the sandbox's no-window status)


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m taichi_dem_mps.scene", description=__doc__.split("\n")[0])
    ap.add_argument("scene", help="a scene name in scenes/ (e.g. dam_break) or a path to a .toml file")
    ap.add_argument("--out", type=Path, help="output folder (default renders/NAME/)")
    ap.add_argument("--duration", type=float, help="simulated time to run (s)")
    ap.add_argument("--l0", type=float, help="particle spacing (m)")
    step = ap.add_mutually_exclusive_group()
    step.add_argument("--dt", type=float, help="fixed time step (s)")
    step.add_argument("--courant", type=float, help="time step from this Courant number")
    ap.add_argument("--preset", choices=tuple(PRESETS),
                    help="a bundle of the accuracy knobs (config.PRESETS); --dt, --courant, --precision still win")
    ap.add_argument("--precision", choices=("float32", "float64"))
    ap.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu")
    ap.add_argument("--threads", type=int, help="CPU threads (1 makes a run bit-for-bit repeatable)")
    ap.add_argument("--no-video", action="store_true", help="skip the MP4/GIF")
    ap.add_argument("--fps", type=float, default=30.0, help="video frames per simulated second")
    ap.add_argument("--renderer", choices=("numpy", "ggui"), default="numpy",
                    help="what draws the video frames and snapshots: numpy (default) or GGUI "
                         "offscreen (needs a Vulkan device, no display)")
    ap.add_argument("--vtk", action="store_true",
                    help="also write ParaView particle files (vtk/NAME_*.vtu and NAME.vtu.series) at the frame times")
    ap.add_argument("--checkpoint-every", type=float, metavar="S",
                    help="write a checkpoint every S simulated seconds (overrides output.checkpoint_interval)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the unfinished run in .NAME.partial/ from its newest checkpoint")
    ap.add_argument("--force", action="store_true",
                    help="replace an existing output folder (and start over from an unfinished run)")
    ap.add_argument("--cache", type=Path, help="folder of cached packings (default renders/.cache)")
    ap.add_argument("--packing-seed", type=int, metavar="N",
                    help="another realisation of the settled pile (packing.seed; 0: the fill as drawn)")
    ap.add_argument("--final-state", action="store_true",
                    help="also write final_state.npz: every particle's x, v, p, kind, body at the end and x0 at t = 0")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    return ap.parse_args(argv)


def positive(value, name):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}: must be a positive number, got {value}")
    return value


def apply_overrides(scene, args):
    """Command-line knobs replace the scene's values, checked like the file's own."""
    changes = {}
    if positive(args.l0, "--l0") is not None:
        changes["l0"] = args.l0
    if positive(args.dt, "--dt") is not None:
        changes["dt"] = args.dt
        changes["courant"] = 0.0
    if args.courant is not None:
        if not 0 < args.courant <= 1:
            raise ConfigError(f"--courant: must be in (0, 1], got {args.courant}")
        changes["courant"] = args.courant
    if args.precision:
        changes["precision"] = args.precision
    if changes:
        scene = scene.with_solver(**changes)
    if positive(args.duration, "--duration") is not None:
        scene = replace(scene, duration=args.duration)
    if args.packing_seed is not None:
        if args.packing_seed < 0:
            raise ConfigError(f"--packing-seed: must be >= 0, got {args.packing_seed}")
        scene = replace(scene, packing=replace(scene.packing, seed=args.packing_seed))
    if positive(args.checkpoint_every, "--checkpoint-every") is not None:
        scene = replace(scene, output=replace(scene.output, checkpoint_interval=args.checkpoint_every))
    positive(args.fps, "--fps")
    if (args.vtk or not args.no_video) and scene.duration * args.fps > MAX_RECORDS:
        raise ConfigError(f"--fps: {args.fps:g} frames/s over {scene.duration:g} s makes more than "
                          f"{MAX_RECORDS:,} frames")
    check_run_size(scene)
    if args.threads is not None and args.threads < 1:
        raise ConfigError(f"--threads: must be >= 1, got {args.threads}")
    return scene


class Progress:
    """One self-rewriting line on a terminal: simulated time, steps per second, ETA."""

    def __init__(self, total, enabled, t_start=0.0, steps_start=0):
        self.total = total
        # where the run (or its resumed part) began, so rates count only this process's work
        self.t_start = t_start
        self.steps_start = steps_start
        self.enabled = enabled and sys.stderr.isatty()
        self.start = time.perf_counter()
        self.last = 0.0

    def update(self, t, steps):
        now = time.perf_counter()
        if not self.enabled or now - self.last < 0.2:
            return
        self.last = now
        elapsed = now - self.start
        done = t - self.t_start
        eta = elapsed * (self.total - t) / done if done > 0 else float("nan")
        sys.stderr.write(f"\r  t = {t:7.3f} / {self.total:.3f} s  {(steps - self.steps_start) / elapsed:7.1f} steps/s  "
                         f"ETA {eta:6.1f} s ")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def output_times(duration, interval):
    n = int(math.floor(duration / interval + 1e-9))
    times = [k * interval for k in range(1, n + 1)]
    if not times or times[-1] < duration - 1e-12:
        times.append(duration)
    return times


class Schedule:
    """The simulated times at which a run samples its recorders, renders frames and writes
    checkpoints, and how many of each are done (a checkpoint stores ``done``; a resume continues
    from it). A time is due at the first step that reaches it: steps are not shortened to land
    on it."""

    def __init__(self, sim, duration, interval, frame_times, checkpoint_interval, done=None,
                 snapshot_times=()):
        self.sim = sim
        checkpoints = output_times(duration, checkpoint_interval) if checkpoint_interval else []
        self.times = {
            "samples": output_times(duration, interval),
            "frames": list(frame_times),
            "snapshots": [t for t in snapshot_times if t <= duration + 1e-9],
            # none at the end: the finished run is then written out instead
            "checkpoints": [t for t in checkpoints if t < duration - 1e-12],
        }
        self.done = {name: 0 for name in self.times}
        self.done.update(done or {})

    def due(self, name):
        k = self.done[name]
        times = self.times[name]
        return k < len(times) and times[k] <= self.sim.t + 1e-9 * self.sim.scene.solver.dt

    def pass_due(self, name):
        """True if a time of ``name`` is due; marks every due one done."""
        return bool(self.passed(name))

    def passed(self, name):
        """The times of ``name`` due now, marked done."""
        start = self.done[name]
        while self.due(name):
            self.done[name] += 1
        return self.times[name][start:self.done[name]]

    def outputs_pending(self):
        return any(self.done[n] < len(self.times[n]) for n in ("samples", "frames", "snapshots"))

    def next_time(self):
        return min(times[self.done[n]] for n, times in self.times.items() if self.done[n] < len(times))


def simulate(sim, recorders, frames, schedule, series, progress, save_checkpoint, stop, snapshots):
    """Step to the end, appending every recorder's sample to ``series`` {name: rows} at each
    output time, rendering frames and snapshots and writing checkpoints at theirs. A stop asked
    for (``stop()``, by a signal) ends the run after the step in progress, with a checkpoint."""
    snap = sim.particles.snapshot()
    while True:
        if schedule.pass_due("frames"):
            frames.render(sim.t, snap)
        for t_asked in schedule.passed("snapshots"):
            snapshots.write(t_asked, sim.t, snap)
        if schedule.pass_due("samples"):
            for r in recorders:
                series[r.name].append(r.sample(sim.t, snap))
        if not schedule.outputs_pending():
            return
        if schedule.pass_due("checkpoints") or stop():
            save_checkpoint(series, {"done": schedule.done, **frames.state()})
        stop.raise_if_asked()
        sim.advance_to(schedule.next_time(), stop)
        snap = sim.particles.snapshot()
        progress.update(sim.t, sim.steps)


def frame_size(view, width=960):
    """(W, H) pixels for a view: 960 wide, tall enough for its aspect plus the time stamp,
    a multiple of 16 (what video encoders want) and at least 240."""
    (x0, x1), (y0, y1) = view
    if (x1 - x0) / (y1 - y0) > 3:
        width = 1280
    height = width * (y1 - y0) / (x1 - x0) + 48
    return width, int(max(240, min(width, 16 * math.ceil(height / 16))))


class Frames:
    """Outputs sampled in simulated time at the frame rate: video frames and/or VTK files."""

    def __init__(self, writer, vtk, view, l0, gauges=(), discs=None):
        self.writer = writer
        self.vtk = vtk
        self.view = view
        self.l0 = l0
        self.gauges = gauges
        self.discs = discs  # render_frame's disc drawing (None: numpy)

    def render(self, t, snap):
        from .render import render_frame
        if self.writer is not None:
            self.writer.append(render_frame(snap, self.view, t=t, size=frame_size(self.view), l0=self.l0,
                                            gauges=self.gauges, discs=self.discs))
        if self.vtk is not None:
            self.vtk.write(t, snap)

    def state(self):
        return {"video_frames": self.writer.n_frames if self.writer is not None else 0,
                "vtk_files": list(self.vtk.files) if self.vtk is not None else []}

    def resume(self, state, folder, name):
        """Carry on from a checkpoint's ``state``: the video frames written up to it go into the
        new video first (the interrupted MP4 is moved aside while it is read, so a resume that
        is itself interrupted finds it again), and the VTK index keeps its files."""
        if self.vtk is not None:
            self.vtk.files = list(state["vtk_files"])
        if self.writer is None or not state["video_frames"]:
            return
        old, aside = folder / f"{name}.mp4", folder / f"{name}.interrupted.mp4"
        try:
            if not aside.exists():
                os.replace(old, aside)
            self.writer.replay(aside, state["video_frames"])
        except (OSError, RuntimeError, ValueError) as err:
            raise ConfigError(f"--resume: cannot carry the partial video over ({err}); "
                              f"start over with --force") from None
        aside.unlink()


def snapshot_name(t):
    return f"snapshot_{t:.2f}s.png"


class Snapshots:
    """PNG pictures of the scene at the times the scene file asks for (``output.snapshots``),
    named by the time asked for, stamped with the time of the step that reached it."""

    def __init__(self, folder, view, l0, gauges=(), discs=None):
        self.folder = folder
        self.view = view
        self.l0 = l0
        self.gauges = gauges
        self.discs = discs

    def write(self, t_asked, t, snap):
        import imageio.v3 as iio
        from .render import render_frame
        frame = render_frame(snap, self.view, t=t, size=frame_size(self.view, 1600), l0=self.l0,
                             gauges=self.gauges, discs=self.discs)
        iio.imwrite(self.folder / snapshot_name(t_asked), frame)


def write_series(folder, recorder, rows):
    with open(folder / f"{recorder.name}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(recorder.header)
        for row in rows:
            w.writerow([f"{v:.9g}" for v in row])


def report_landslide(sim, folder, series, recorders):
    """Gauge plot and crests, the slide at entry, the deposit, and Heller & Hager's estimate
    (``recorders``: {name: recorder})."""
    from .diagnostics import deposit, first_crest
    from .plots import plot_gauges
    from .references import heller_hager_wave_height
    out = sim.scene.output
    report = {}
    if "gauges" in series:
        rec = recorders["gauges"]
        data = np.array(series["gauges"])
        t = data[:, 0]
        plot_gauges(folder / "gauges.png", [(name, t, data[:, 1 + k]) for k, name in enumerate(rec.header[1:])],
                    sim.scene.name)
        report["gauges"] = {}
        for k, name in enumerate(rec.header[1:]):
            eta = data[:, 1 + k]
            tc, hc = first_crest(t, eta)
            report["gauges"][name] = {"first_crest_time_s": tc, "first_crest_height_m": hc,
                                      "max_elevation_m": float(eta.max()),
                                      "max_elevation_time_s": float(t[int(np.argmax(eta))]),
                                      "min_elevation_m": float(eta.min()),
                                      "max_wave_height_m": float(eta.max() - eta.min())}
    if "slide" in series:
        rec = recorders["slide"]
        snap = sim.particles.snapshot()
        report["deposit"] = deposit(snap, rec.solid)
        entry = report["entry"] = rec.entry(series["slide"])
        if entry is not None and "gauges" in report:
            h = out.slide.level
            toe_to_shore = h / math.tan(math.radians(out.slide.slope))
            estimates = {}
            for xg, name in zip(out.gauges.x, report["gauges"]):
                H, P, H_M, x_M = heller_hager_wave_height(
                    entry["front_velocity_m_s"], entry["thickness_m"], entry["mass_kg_per_m"],
                    h, out.slide.slope, xg + toe_to_shore)
                estimates[name] = {"wave_height_m": H, "impulse_product": P, "max_height_m": H_M,
                                   "max_height_distance_m": x_M,
                                   "simulated_max_wave_height_m": report["gauges"][name]["max_wave_height_m"]}
            report["heller_hager_2010"] = estimates
    return report


def report_series(sim, folder, series, recorders):
    """Plots and figures of merit for the series a scene records (by its ``recorders``)."""
    recorders = {r.name: r for r in recorders}
    from .plots import plot_bottom_pressure, plot_front  # matplotlib: only once a run has ended
    from .references import front_error
    out = sim.scene.output
    g = abs(sim.scene.gravity[1])
    report = {}
    if "front" in series:
        t, front = np.array(series["front"]).T
        a = out.front.column_width
        plot_front(folder / "front.png", t, front, a, g)
        try:
            report["front_rms_relative_error"] = front_error(t, front, a, g)
        except ValueError as err:
            report["front_rms_relative_error"] = None
            report["front_note"] = str(err)
    if "bottom_pressure" in series:
        t, p = np.array(series["bottom_pressure"]).T
        rho = next(m.density for m in sim.layout.materials if m.phase == "water")
        h = out.bottom_pressure.depth
        plot_bottom_pressure(folder / "bottom_pressure.png", t, p, rho, g, h)
        last = t >= t[-1] - 1.0
        report["p_bottom_mean_last_second"] = float(p[last].mean())
        report["rho_g_h"] = rho * g * h
        report["p_bottom_hydrostatic"] = recorders["bottom_pressure"].hydrostatic
    if "body_height" in series:
        from .dem import RESTITUTION_TARGET
        from .diagnostics import rebounds
        from .plots import plot_rebounds
        t, h = np.array(series["body_height"]).T
        apex_t, apex_h, e = rebounds(t, h)
        with open(folder / "rebounds.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(("bounce", "t", "apex_height", "restitution"))
            for k, (tk, hk) in enumerate(zip(apex_t, apex_h)):
                w.writerow((k, f"{tk:.6g}", f"{hk:.6g}", f"{e[k - 1]:.4f}" if k else ""))
        plot_rebounds(folder / "rebounds.png", t, h, apex_t, apex_h, RESTITUTION_TARGET)
        report["restitution_per_bounce"] = [round(float(v), 4) for v in e]
    report.update(report_landslide(sim, folder, series, recorders))
    return report


CACHE_DIR = REPO_RENDERS / ".cache"


def start_from_packing(scene, args):
    """For a scene with a packing run (packing.has_packing): its settled state (computed, or
    reused from the cache)."""
    from .packing import has_packing, packed_layout
    if not has_packing(scene):
        return None

    def report(t, speed):
        if not args.quiet and sys.stderr.isatty():
            sys.stderr.write(f"\r  packing: t = {t:6.3f} s, RMS speed {speed:7.4f} m/s ")
            sys.stderr.flush()

    cache = args.cache if args.cache is not None else CACHE_DIR
    result = packed_layout(scene, cache, arch=args.arch, threads=args.threads, progress=report)
    if not args.quiet and sys.stderr.isatty():
        sys.stderr.write("\n")
    return result


def partial_folder(target):
    """Where a run writes until it has finished: beside the target, hidden, under a name that a
    later ``--resume`` of the same target finds."""
    return target.parent / f".{target.name}.partial"


def run_settings(args):
    """The options besides the scene that shape a run's outputs: a resume must use the same."""
    return {"fps": args.fps, "video": not args.no_video, "vtk": args.vtk}


def prepare_work_folder(work, args, description):
    """Make the folder a fresh run writes into, or find the checkpoint a resumed one continues
    from (returned; None for a fresh run). An unfinished run's folder that holds a checkpoint
    is replaced only with --force; one without a checkpoint holds nothing to resume."""
    from .checkpoint import Checkpoint, newest
    saved = newest(work / CHECKPOINTS)
    if args.resume:
        if saved is None:
            raise ConfigError(f"--resume: no checkpoint in {work / CHECKPOINTS} to continue from")
        ckpt = Checkpoint(saved)
        ckpt.check_matches(description)
        return ckpt
    if saved is not None and not args.force:
        raise ConfigError(f"{work} holds an unfinished run (checkpoint at t = {Checkpoint(saved).t:.4f} s); "
                          f"pass --resume to continue it or --force to start over")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return None


class Stopped(Exception):
    """A run that ended early, leaving its partial outputs (and checkpoints) in its work folder."""

    def __init__(self, message, exit_code, resumable):
        super().__init__(message)
        self.exit_code = exit_code
        self.resumable = resumable


def stopped(err, sim, work):
    """The Stopped report for a failure or an interruption: what happened, where the partial
    run lies and which checkpoint it can go on from."""
    from .checkpoint import Checkpoint, newest
    saved = newest(work / CHECKPOINTS)
    if saved is None:
        where = (f"partial outputs in {work}; no checkpoint was written (set "
                 f"output.checkpoint_interval or --checkpoint-every to keep some)")
    else:
        where = f"partial outputs in {work}; last good checkpoint {saved} (t = {Checkpoint(saved).t:.4f} s)"
    if isinstance(err, Interrupted):
        return Stopped(f"{err} at step {sim.steps}, t = {sim.t:.4f} s; {where}", err.exit_code, True)
    # The same scene would fail the same way: no resume hint, the checkpoint is for inspection.
    return Stopped(f"simulation stopped: {err}\n{where}", 3, False)


def run(args):
    # Taichi is imported only here, after the scene has been read: a bad scene is refused at once.
    from .checkpoint import describe, save
    from .diagnostics import recorders_for
    from .packing import code_digest
    from .solver import Simulation
    from .video import VideoWriter, frame_times

    scene = apply_overrides(load_scene(args.scene, args.preset), args)
    discs = open_discs(args.renderer)
    target = args.out if args.out is not None else REPO_RENDERS / scene.name
    if target.exists() and not args.force:
        raise ConfigError(f"--out: {target} already exists; pass --force to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    work = partial_folder(target)
    description = describe(scene, run_settings(args))
    ckpt = prepare_work_folder(work, args, description)
    stepping = False
    try:
        t0 = time.perf_counter()
        packing = start_from_packing(scene, args)
        sim = Simulation(scene, arch=args.arch, threads=args.threads,
                         layout=packing.layout if packing else None)
        for warning in sim.warnings:
            print(warning, file=sys.stderr)
        if ckpt is not None:
            ckpt.restore(sim)
        build_s = time.perf_counter() - t0
        recorders = recorders_for(sim)
        progress = Progress(scene.duration, not args.quiet, sim.t, sim.steps)
        t1, cpu1 = time.perf_counter(), time.process_time()
        view = ((sim.layout.lower[0], sim.layout.upper[0]), (sim.layout.lower[1], sim.layout.upper[1]))
        gauges = scene.output.gauges.x if scene.output.gauges else ()
        snapshots = Snapshots(work, view, scene.solver.l0, gauges, discs)
        vtk = None
        if args.vtk:
            from .vtk import VTKSeries
            (work / "vtk").mkdir(exist_ok=True)
            vtk = VTKSeries(work / "vtk", scene.name)
        times = frame_times(scene.duration, args.fps) if args.vtk or not args.no_video else []
        schedule = Schedule(sim, scene.duration, scene.output.interval, times,
                            scene.output.checkpoint_interval, ckpt.progress["done"] if ckpt else None,
                            scene.output.snapshots)
        series = initial_series(sim, recorders) if ckpt is None else ckpt.series()

        def save_checkpoint(series, state):
            save(work / CHECKPOINTS, sim, description, series, state)

        stepping = True
        try:
            with StopOnSignal() as stop, \
                    (VideoWriter(work, scene.name, fps=args.fps) if not args.no_video
                     else contextlib.nullcontext()) as writer:
                frames = Frames(writer, vtk, view, scene.solver.l0, gauges, discs)
                if ckpt is not None:
                    frames.resume(ckpt.progress, work, scene.name)
                simulate(sim, recorders, frames, schedule, series, progress, save_checkpoint, stop, snapshots)
        except (SimulationFailure, Interrupted) as err:
            progress.close()
            write_all_series(work, recorders, series)
            raise stopped(err, sim, work) from None
        finally:
            if vtk is not None:
                vtk.close()
        wall, cpu = time.perf_counter() - t1, time.process_time() - cpu1
        progress.close()
        write_all_series(work, recorders, series)
        if args.final_state:
            snap = sim.particles.snapshot()
            np.savez(work / "final_state.npz", x0=sim.layout.x, **{k: snap[k] for k in ("x", "v", "p", "kind", "body")})
        summary = {
            "scene": scene.name,
            "source": scene.source,
            "particles": sim.counts(),
            "tank": {"lower": list(sim.layout.lower), "upper": list(sim.layout.upper)},
            "steps": sim.steps,
            "simulated_time_s": sim.t,
            "wall_time_s": wall,
            # all threads' CPU time: with one thread it is the wall time a busy machine hides
            "cpu_time_s": cpu,
            "build_time_s": build_s,
            "resumed_from_s": ckpt.t if ckpt else None,
            "dt_min_s": sim.dt_min,
            "dt_max_s": sim.dt_max,
            "steps_reduced_by_limits": sim.reduced_steps,
            "warnings": sim.warnings,
            "fluid_put_back_out_of_walls": int(sim.wall_guard.pushed[None]),
            "dem_substeps": sim.dem.substeps if sim.dem is not None else 0,
            "pressure_iterations_per_step": sim.pressure_iterations / max(sim.steps, 1),
            "preset": scene.preset,
            "settings": sim.settings(),
            "arch": args.arch,
            "threads": args.threads,
            "stage_profile": sim.profile.as_dict(),
            "code_digest": code_digest()[:16],  # which source made this run (packing.code_digest)
        }
        if packing:
            summary["packing"] = {"cache_key": packing.key, "seed": scene.packing.seed,
                                  "preset": scene.packing.preset, "reused": packing.reused,
                                  "settle_time_s": packing.time, "steps": packing.steps,
                                  "rms_speed_m_s": packing.rms_speed}
        summary.update(report_series(sim, work, series, recorders))
        entry = summary.get("entry")
        shots = schedule.times["snapshots"][:schedule.done["snapshots"]]
        if shots:
            summary["snapshots"] = [{"t_s": t, "file": snapshot_name(t),
                                     "t_after_entry_s": t - entry["time_s"] if entry else None} for t in shots]
        (work / "summary.json").write_text(json.dumps(summary, indent=2))
        shutil.rmtree(work / CHECKPOINTS, ignore_errors=True)
        if target.exists():
            shutil.rmtree(target)
        work.rename(target)
    except BaseException:
        # A fresh run refused before its first step leaves nothing behind; once it steps (or
        # when it resumes) its folder stays for --resume.
        if ckpt is None and not stepping:
            shutil.rmtree(work, ignore_errors=True)
        raise
    finally:
        if discs is not None:
            discs.close()
    return target, summary


def open_discs(renderer):
    """render_frame's disc drawing for --renderer: None for numpy, or GGUI's, which looks for a
    Vulkan device now (VulkanMissing if none), before the run builds or writes anything."""
    if renderer == "numpy":
        return None
    from .render_ggui import GGUIDiscs
    return GGUIDiscs()


def initial_series(sim, recorders):
    snap = sim.particles.snapshot()
    return {r.name: [r.sample(0.0, snap)] for r in recorders}


def write_all_series(folder, recorders, series):
    for r in recorders:
        write_series(folder, r, series[r.name])


def resume_command(argv):
    """The command line that continues an interrupted run."""
    return shlex.join([sys.executable, "-m", "taichi_dem_mps.scene",
                       *(a for a in argv if a != "--resume"), "--resume"])


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        target, summary = run(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except VulkanMissing as err:
        print(err, file=sys.stderr)
        return EXIT_NO_VULKAN
    except Stopped as err:
        print(err, file=sys.stderr)
        if err.resumable:
            print(f"resume with: {resume_command(argv)}", file=sys.stderr)
        return err.exit_code
    print(f"{summary['scene']}: {summary['steps']} steps, {summary['simulated_time_s']:.3f} s simulated "
          f"in {summary['wall_time_s']:.1f} s wall -> {target}")
    if not args.quiet:
        print(format_profile(summary["stage_profile"], summary["wall_time_s"]))
    return 0


def format_profile(profile, wall):
    """The per-stage profile as lines: stage, calls, seconds, share of the run's wall time."""
    return "\n".join(f"  {name:20s} {entry['calls']:8d} calls {entry['seconds']:9.2f} s "
                     f"{100 * entry['seconds'] / max(wall, 1e-12):5.1f} %" for name, entry in profile.items())


if __name__ == "__main__":
    sys.exit(main())
