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


def simulate(sim, recorders, frames, duration, interval, progress, snapshots=None):
    """Step to the end, sampling every recorder at each output time, rendering frames and
    snapshots at theirs (at the first step that reaches the time: steps are not shortened to
    land on it); returns the series {name: rows}."""
    snap = sim.particles.snapshot()
    series = {r.name: [r.sample(0.0, snap)] for r in recorders}

    def record(t, snap):
        for r in recorders:
            series[r.name].append(r.sample(t, snap))

    queues = [(output_times(duration, interval), record)]
    if frames:
        queues.append((list(frames.times), frames.render))
    if snapshots:
        queues.append((list(snapshots.times), snapshots.write))
    while any(q for q, _ in queues):
        for queue, action in queues:
            if queue and queue[0] <= sim.t + 1e-9 * sim.scene.solver.dt:
                action(sim.t, snap)
                while queue and queue[0] <= sim.t + 1e-9 * sim.scene.solver.dt:
                    queue.pop(0)
        pending = [q[0] for q, _ in queues if q]
        if pending:
            sim.advance_to(min(pending))
            snap = sim.particles.snapshot()
        progress.update(sim.t, sim.steps)
    return series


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

    def __init__(self, writer, vtk, times, view, l0, gauges=()):
        self.writer = writer
        self.vtk = vtk
        self.times = times
        self.view = view
        self.l0 = l0
        self.gauges = gauges

    def render(self, t, snap):
        from .render import render_frame
        if self.writer is not None:
            self.writer.append(render_frame(snap, self.view, t=t, size=frame_size(self.view), l0=self.l0,
                                            gauges=self.gauges))
        if self.vtk is not None:
            self.vtk.write(t, snap)


class Snapshots:
    """PNG pictures of the scene at the times the scene file asks for (``output.snapshots``),
    named ``snapshot_<t>s.png``."""

    def __init__(self, folder, times, view, l0, gauges=()):
        self.folder = folder
        self.times = times
        self.view = view
        self.l0 = l0
        self.gauges = gauges
        self.written = []

    def write(self, t, snap):
        import imageio.v3 as iio
        from .render import render_frame
        frame = render_frame(snap, self.view, t=t, size=frame_size(self.view, 1600), l0=self.l0,
                             gauges=self.gauges)
        path = self.folder / f"snapshot_{t:.2f}s.png"
        iio.imwrite(path, frame)
        self.written.append((t, path.name))


def write_series(folder, recorder, rows):
    with open(folder / f"{recorder.name}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(recorder.header)
        for row in rows:
            w.writerow([f"{v:.9g}" for v in row])


def report_landslide(sim, folder, series, recorders):
    """Gauge plot and crests, the slide at entry, the deposit, and Heller & Hager's estimate."""
    from .diagnostics import deposit, first_crest
    from .plots import plot_gauges
    from .references import heller_hager_wave_height
    out = sim.scene.output
    report = {}
    if "gauges" in series:
        rec = next(r for r in recorders if r.name == "gauges")
        data = np.array(series["gauges"])
        t = data[:, 0]
        plot_gauges(folder / "gauges.png", t, data[:, 1:].T, list(rec.header[1:]), sim.scene.name)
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
        rec = next(r for r in recorders if r.name == "slide")
        snap = sim.particles.snapshot()
        report["deposit"] = deposit(snap, rec.solid)
        report["entry"] = rec.entry
        if rec.entry is not None and "gauges" in report:
            h = out.slide.level
            toe_to_shore = h / math.tan(math.radians(out.slide.slope))
            estimates = {}
            for xg, name in zip(out.gauges.x, report["gauges"]):
                H, P, H_M, x_M = heller_hager_wave_height(
                    rec.entry["front_velocity_m_s"], rec.entry["thickness_m"], rec.entry["mass_kg_per_m"],
                    h, out.slide.slope, xg + toe_to_shore)
                estimates[name] = {"wave_height_m": H, "impulse_product": P, "max_height_m": H_M,
                                   "max_height_distance_m": x_M,
                                   "simulated_max_wave_height_m": report["gauges"][name]["max_wave_height_m"]}
            report["heller_hager_2010"] = estimates
    return report


def report_series(sim, folder, series, recorders=()):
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
    report.update(report_landslide(sim, folder, series, recorders))
    return report


CACHE_DIR = REPO_RENDERS / ".cache"


def start_from_packing(scene, args):
    """For a scene with gates or fills: its settled pile (computed, or reused from the cache)."""
    if not (scene.gates or scene.fills):
        return None
    from .packing import packed_layout

    def report(t, speed):
        if not args.quiet and sys.stderr.isatty():
            sys.stderr.write(f"\r  packing: t = {t:6.3f} s, fastest solid particle {speed:7.4f} m/s ")
            sys.stderr.flush()

    result = packed_layout(scene, CACHE_DIR, arch=args.arch, threads=args.threads, progress=report)
    if not args.quiet and sys.stderr.isatty():
        sys.stderr.write("\n")
    return result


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
        packing = start_from_packing(scene, args)
        sim = Simulation(scene, arch=args.arch, threads=args.threads,
                         layout=packing.layout if packing else None)
        build_s = time.perf_counter() - t0
        recorders = recorders_for(sim)
        progress = Progress(scene.duration, not args.quiet)
        t1 = time.perf_counter()
        view = ((sim.layout.lower[0], sim.layout.upper[0]), (sim.layout.lower[1], sim.layout.upper[1]))
        gauges = scene.output.gauges.x if scene.output.gauges else ()
        vtk = None
        if args.vtk:
            from .vtk import VTKSeries
            (work / "vtk").mkdir()
            vtk = VTKSeries(work / "vtk", scene.name)
        times = list(frame_times(scene.duration, args.fps))
        shots = [t for t in scene.output.snapshots if t <= scene.duration + 1e-9]
        snapshots = Snapshots(work, shots, view, scene.solver.l0, gauges)
        if args.no_video:
            frames = Frames(None, vtk, times, view, scene.solver.l0) if vtk else None
            series = simulate(sim, recorders, frames, scene.duration, scene.output.interval, progress,
                              snapshots)
        else:
            with VideoWriter(work, scene.name, fps=args.fps) as writer:
                frames = Frames(writer, vtk, times, view, scene.solver.l0, gauges)
                series = simulate(sim, recorders, frames, scene.duration, scene.output.interval, progress,
                                  snapshots)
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
        if packing:
            summary["packing"] = {"cache_key": packing.key, "reused": packing.reused,
                                  "settle_time_s": packing.time, "steps": packing.steps,
                                  "rms_solid_speed_m_s": packing.rms_speed}
        if snapshots.written:
            summary["snapshots"] = [{"t_s": t, "file": name} for t, name in snapshots.written]
        summary.update(report_series(sim, work, series, recorders))
        entry = summary.get("entry")
        for shot in summary.get("snapshots", []):
            shot["t_after_entry_s"] = shot["t_s"] - entry["time_s"] if entry else None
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
