"""Run a scene: ``python -m taichi_dem_mps.scene NAME|PATH [options]``.

Build the simulation from the scene file, step it to the end, record its series at the output
interval, render frames sampled in simulated time, and write everything into the output
folder (default ``renders/NAME/``): summary.json, one CSV and plot per series, NAME.mp4/.gif.
Outputs are written to a temporary folder beside the target and moved into place at the end,
so a failed run leaves nothing half-written.
"""

import argparse
import csv
import json
import math
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .config import ConfigError, load_scene
from .failures import SimulationFailure

REPO_RENDERS = Path(__file__).resolve().parent.parent / "renders"


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m taichi_dem_mps.scene", description=__doc__.split("\n")[0])
    ap.add_argument("scene", help="a scene name in scenes/ (e.g. dam_break) or a path to a .toml file")
    ap.add_argument("--out", type=Path, help="output folder (default renders/NAME/)")
    ap.add_argument("--duration", type=float, help="simulated time to run (s)")
    ap.add_argument("--l0", type=float, help="particle spacing (m)")
    step = ap.add_mutually_exclusive_group()
    step.add_argument("--dt", type=float, help="fixed time step (s)")
    step.add_argument("--courant", type=float, help="time step from this Courant number")
    ap.add_argument("--precision", choices=("float32", "float64"))
    ap.add_argument("--arch", choices=("cpu", "cuda", "vulkan"), default="cpu")
    ap.add_argument("--threads", type=int, help="CPU threads (1 makes a run bit-for-bit repeatable)")
    ap.add_argument("--no-video", action="store_true", help="skip the MP4/GIF")
    ap.add_argument("--fps", type=float, default=30.0, help="video frames per simulated second")
    ap.add_argument("--vtk", action="store_true",
                    help="also write ParaView particle files (vtk/NAME_*.vtu and NAME.vtu.series) at the frame times")
    ap.add_argument("--force", action="store_true", help="replace an existing output folder")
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
    positive(args.fps, "--fps")
    if args.threads is not None and args.threads < 1:
        raise ConfigError(f"--threads: must be >= 1, got {args.threads}")
    return scene


class Progress:
    """One self-rewriting line on a terminal: simulated time, steps per second, ETA."""

    def __init__(self, total, enabled):
        self.total = total
        self.enabled = enabled and sys.stderr.isatty()
        self.start = time.perf_counter()
        self.last = 0.0

    def update(self, t, steps):
        now = time.perf_counter()
        if not self.enabled or now - self.last < 0.2:
            return
        self.last = now
        elapsed = now - self.start
        eta = elapsed * (self.total - t) / t if t > 0 else float("nan")
        sys.stderr.write(f"\r  t = {t:7.3f} / {self.total:.3f} s  {steps / elapsed:7.1f} steps/s  "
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


def simulate(sim, recorders, frames, duration, interval, progress):
    """Step to the end, sampling every recorder at each output time and rendering frames at
    theirs (at the first step that reaches the time: steps are not shortened to land on it);
    returns the series {name: rows}."""
    snap = sim.particles.snapshot()
    series = {r.name: [r.sample(0.0, snap)] for r in recorders}
    frame_queue = list(frames.times) if frames else []
    sample_queue = output_times(duration, interval)
    while sample_queue or frame_queue:
        due = lambda queue: bool(queue) and queue[0] <= sim.t + 1e-9 * sim.scene.solver.dt  # noqa: E731
        if due(frame_queue):
            frames.render(sim.t, snap)
            while due(frame_queue):
                frame_queue.pop(0)
        if due(sample_queue):
            for r in recorders:
                series[r.name].append(r.sample(sim.t, snap))
            while due(sample_queue):
                sample_queue.pop(0)
        if sample_queue or frame_queue:
            sim.advance_to(min(sample_queue[:1] + frame_queue[:1]))
            snap = sim.particles.snapshot()
        progress.update(sim.t, sim.steps)
    return series


class Frames:
    """Outputs sampled in simulated time at the frame rate: video frames and/or VTK files."""

    def __init__(self, writer, vtk, times, view, l0):
        self.writer = writer
        self.vtk = vtk
        self.times = times
        self.view = view
        self.l0 = l0

    def render(self, t, snap):
        from .render import render_frame
        if self.writer is not None:
            self.writer.append(render_frame(snap, self.view, t=t, size=(960, 480), l0=self.l0))
        if self.vtk is not None:
            self.vtk.write(t, snap)


def write_series(folder, recorder, rows):
    with open(folder / f"{recorder.name}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(recorder.header)
        for row in rows:
            w.writerow([f"{v:.9g}" for v in row])


def report_series(sim, folder, series):
    """Plots and figures of merit for the series a scene records."""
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
    return report


def run(args):
    # Taichi is imported only here, after the scene has been read: a bad scene is refused at once.
    from .diagnostics import recorders_for
    from .solver import Simulation
    from .video import VideoWriter, frame_times

    scene = apply_overrides(load_scene(args.scene), args)
    target = args.out if args.out is not None else REPO_RENDERS / scene.name
    if target.exists() and not args.force:
        raise ConfigError(f"--out: {target} already exists; pass --force to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{scene.name}-", dir=target.parent))
    try:
        t0 = time.perf_counter()
        sim = Simulation(scene, arch=args.arch, threads=args.threads)
        build_s = time.perf_counter() - t0
        recorders = recorders_for(sim)
        progress = Progress(scene.duration, not args.quiet)
        t1 = time.perf_counter()
        view = ((sim.layout.lower[0], sim.layout.upper[0]), (sim.layout.lower[1], sim.layout.upper[1]))
        vtk = None
        if args.vtk:
            from .vtk import VTKSeries
            (work / "vtk").mkdir()
            vtk = VTKSeries(work / "vtk", scene.name)
        times = list(frame_times(scene.duration, args.fps))
        if args.no_video:
            frames = Frames(None, vtk, times, view, scene.solver.l0) if vtk else None
            series = simulate(sim, recorders, frames, scene.duration, scene.output.interval, progress)
        else:
            with VideoWriter(work, scene.name, fps=args.fps) as writer:
                frames = Frames(writer, vtk, times, view, scene.solver.l0)
                series = simulate(sim, recorders, frames, scene.duration, scene.output.interval, progress)
        if vtk is not None:
            vtk.close()
        wall = time.perf_counter() - t1
        progress.close()
        for r in recorders:
            write_series(work, r, series[r.name])
        summary = {
            "scene": scene.name,
            "source": scene.source,
            "particles": sim.counts(),
            "steps": sim.steps,
            "simulated_time_s": sim.t,
            "wall_time_s": wall,
            "build_time_s": build_s,
            "dt_min_s": sim.dt_min,
            "dt_max_s": sim.dt_max,
            "steps_reduced_by_limits": sim.reduced_steps,
            "pressure_iterations_per_step": sim.pressure_iterations / max(sim.steps, 1),
            "settings": sim.settings(),
            "arch": args.arch,
            "threads": args.threads,
            "stage_profile": sim.profile.as_dict(),
        }
        summary.update(report_series(sim, work, series))
        (work / "summary.json").write_text(json.dumps(summary, indent=2))
        if target.exists():
            shutil.rmtree(target)
        work.rename(target)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return target, summary


def main(argv=None):
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        target, summary = run(args)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except SimulationFailure as err:
        print(f"simulation stopped: {err}", file=sys.stderr)
        return 3
    print(f"{summary['scene']}: {summary['steps']} steps, {summary['simulated_time_s']:.3f} s simulated "
          f"in {summary['wall_time_s']:.1f} s wall -> {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
