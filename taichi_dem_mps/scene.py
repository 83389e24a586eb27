"""Run a scene: ``python -m taichi_dem_mps.scene NAME|PATH [options]``.

Parse the command line, build the simulation from the scene file, step it to the end (sampling
its series at the output interval, rendering frames sampled in simulated time, writing
checkpoints), and write everything into the output folder (default ``renders/NAME/``):
summary.json, one CSV and plot per series, NAME.mp4/.gif. The run fills ``.NAME.partial/``
first and is moved into place at the end; a run stopped early leaves it, with its checkpoints,
for ``--resume``.

The rooms: cli (the flags), schedule (when outputs are due, and the stepping loop), frames (video
frames and snapshots), outputs (the folders and CSV series), summary (summary.json, the reports).
"""

import atexit
import contextlib
import json
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

from . import affinity
from .cli import parse_args, resume_command, run_settings, scene_from_args
from .config import ConfigError
from .failures import BackendMissing, SimulationFailure
from .frames import Frames, Snapshots, open_discs, open_vtk
from .interrupts import Interrupted, RaiseOnSignal, StopOnSignal, exits_cleanly
from .outputs import (CACHE_DIR, CHECKPOINTS, EXIT_FAILED, OutputLock, Stopped, partial_folder,
                      prepare_work_folder, publish, result_folder, stopped, write_all_series,
                      write_final_state, written_whole)
from .schedule import Progress, Schedule, initial_series, simulate
from .summary import format_profile, report_series, run_summary, snapshot_entries, write_summary
from .vulkan import VulkanMissing

EXIT_BAD_INPUT = 2  # a bad flag, scene file or output folder: nothing was run
EXIT_NO_DEVICE = 4  # --renderer ggui without a Vulkan device (the sandbox's no-window status), or an --arch without its device


@exits_cleanly("nothing was written")
def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        if args.recover is not None:
            return recover(args.recover)
        target, summary = run(args, argv)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except VulkanMissing as err:
        print(err, file=sys.stderr)
        return EXIT_NO_DEVICE
    except BackendMissing as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_NO_DEVICE
    except Stopped as err:
        print(err, file=sys.stderr)
        if err.resumable:
            print(f"resume with: {resume_command(argv)}", file=sys.stderr)
        return err.exit_code
    except SimulationFailure as err:
        # raised before the first step: settling the pile failed
        print(f"simulation stopped before the run began: {err}\nnothing was written", file=sys.stderr)
        return EXIT_FAILED
    except Interrupted as err:
        # before the first step (settling the pile, building): nothing to keep
        print(f"{err} before the run began; nothing was written (the settled pile is cached only "
              f"once it is complete)", file=sys.stderr)
        return err.exit_code
    print(f"{summary['scene']}: {summary['steps']} steps, {summary['simulated_time_s']:.3f} s simulated "
          f"in {summary['wall_time_s']:.1f} s wall -> {target}")
    capped = summary["pressure_corrections_capped"]
    if capped:
        print(f"note: solver.max_correction_shift shortened {capped} pressure corrections of fluid "
              f"squeezed far past its spacing; many mean a step long for this l0 (summary.json)",
              file=sys.stderr)
    if not args.quiet:
        print(format_profile(summary["stage_profile"], summary["wall_time_s"]))
    return 0


def run(args, argv):
    """Build the run, simulate it to the end, write its results; returns (folder, summary).
    ``argv``, the command line, is kept in the work folder for --recover."""
    scene = scene_from_args(args)
    forget_earlier_runs()
    discs = open_discs(args.renderer)
    try:
        target = result_folder(scene, args)
        # Taichi is imported from here on, once the flags and the scene are good: a bad one is
        # refused at once, without Taichi's banner.
        from .checkpoint import describe
        description = describe(scene, run_settings(args))
        with OutputLock(target):
            work = partial_folder(target)
            ckpt = prepare_work_folder(work, args, description)
            save_command(work, argv)
            try:
                with RaiseOnSignal():
                    scene_run = SceneRun(scene, args, work, description, ckpt, discs)
            except BaseException:
                # A fresh run refused before its first step leaves nothing behind; once it steps
                # (or when it resumes) its folder stays for --resume.
                if ckpt is None:
                    shutil.rmtree(work, ignore_errors=True)
                raise
            scene_run.simulate()
            # Writing the results takes a moment and leaves them whole: a signal now waits for it.
            with StopOnSignal() as stop:
                try:
                    summary = scene_run.write()
                    publish(work, target)
                except OSError as err:  # a full disk: the partial folder stays, named
                    raise stopped(err, scene_run.sim, work) from None
            if stop():
                raise Stopped(f"interrupted by {stop.name()} as the results were written; they are "
                              f"complete in {target}", 128 + stop.signum, False)
    finally:
        if discs is not None:
            discs.close()
    return target, summary


COMMAND = "command.json"  # in the work folder: the command line a run was started with, for --recover


def save_command(work, argv):
    with written_whole(work / COMMAND) as tmp:
        tmp.write_text(json.dumps({"argv": argv, "cwd": os.getcwd()}))


def recover(folder):
    """--recover DIR: the CSVs and summary.json of an unfinished run (one stopped by SIGKILL, a
    power cut, a full disk) from its newest checkpoint, written into its work folder and marked
    partial; the run stays resumable. Returns the exit status."""
    from .checkpoint import Checkpoint, describe, newest
    folder = Path(folder).absolute()
    work = folder if folder.name.startswith(".") and folder.name.endswith(".partial") else partial_folder(folder)
    target = work.parent / work.name[1:-len(".partial")]
    saved = newest(work / CHECKPOINTS)
    if saved is None:
        raise ConfigError(f"--recover: {work} holds no checkpoint of an unfinished run; nothing to recover "
                          f"(a run keeps one every output.checkpoint_interval or --checkpoint-every)")
    try:
        command = json.loads((work / COMMAND).read_text())
    except (OSError, ValueError):
        raise ConfigError(f"--recover: {work / COMMAND} is missing or unreadable: the run's command is not "
                          f"known; rerun the same command with --resume instead") from None
    with contextlib.chdir(command["cwd"]):  # the run's relative paths (scene file, --out, --cache)
        args = parse_args(command["argv"])
        args.quiet = True
        scene = scene_from_args(args)
        forget_earlier_runs()
        description = describe(scene, run_settings(args))
        ckpt = Checkpoint(saved)
        ckpt.check_matches(description)
        discs = open_discs(args.renderer)
        try:
            with OutputLock(target), RaiseOnSignal():
                scene_run = SceneRun(scene, args, work, description, ckpt, discs)
                summary = scene_run.write(recovered_from=saved)
        finally:
            if discs is not None:
                discs.close()
    print(f"{scene.name}: recovered t = {summary['simulated_time_s']:.4f} s of {scene.duration:g} s "
          f"({summary['steps']} steps) from {saved.name}: CSVs and summary.json (marked partial) in {work}")
    resume = resume_command(command["argv"])
    if command["cwd"] != os.getcwd():
        resume = f"cd {shlex.quote(command['cwd'])} && {resume}"
    print(f"resume with: {resume}")
    return 0


def forget_earlier_runs():
    """A run in a process that has run one before (compare, the benches, the tests) starts Taichi
    afresh. Its kernels then load from Taichi's offline cache; in the old Taichi session they
    would belong to new fields and compile again (about 3 s a build on this project's 2-core
    machine). A process that has not started Taichi has nothing to forget, and does not import
    it here: a bad flag is refused without Taichi's banner."""
    runtime = sys.modules.get(f"{__package__}.runtime")
    if runtime is not None:
        runtime.reset()


class SceneRun:
    """One run of a scene in its work folder: built here, then ``simulate`` steps it to the end
    and ``write`` writes its results. ``ckpt``: the checkpoint it resumes from (None: fresh)."""

    def __init__(self, scene, args, work, description, ckpt, discs):
        from .diagnostics import recorders_for
        from .solver import Simulation
        from .video import frame_times
        self.scene, self.args, self.work, self.description, self.ckpt = scene, args, work, description, ckpt
        t0 = time.perf_counter()
        self.packing = start_from_packing(scene, args)
        self.sim = Simulation(scene, arch=args.arch, threads=args.threads,
                              layout=self.packing.layout if self.packing else None)
        for warning in self.sim.warnings:
            print(warning, file=sys.stderr)
        if ckpt is not None:
            ckpt.restore(self.sim)
        self.build_s = time.perf_counter() - t0
        self.recorders = recorders_for(self.sim)
        lower, upper = self.sim.layout.lower, self.sim.layout.upper
        self.view = ((lower[0], upper[0]), (lower[1], upper[1]))
        self.gauges = scene.output.gauges.x if scene.output.gauges else ()
        self.discs = discs
        self.snapshots = Snapshots(work, self.view, scene.solver.l0, self.gauges, discs)
        self.vtk = open_vtk(work, scene.name) if args.vtk else None
        times = frame_times(scene.duration, args.fps) if args.vtk or not args.no_video else []
        self.schedule = Schedule(self.sim, scene.duration, scene.output.interval, times,
                                 scene.output.checkpoint_interval, ckpt.progress["done"] if ckpt else None,
                                 scene.output.snapshots)
        self.series = initial_series(self.sim, self.recorders) if ckpt is None else ckpt.series()
        self.timing = None

    def simulate(self):
        """Step to the end, sampling, rendering and checkpointing on the schedule. A failure or
        a stop asked for by a signal writes the series so far and raises Stopped."""
        sim = self.sim
        progress = Progress(self.scene.duration, not self.args.quiet, sim.t, sim.steps)
        t1, cpu1 = time.perf_counter(), time.process_time()
        try:
            with StopOnSignal() as stop, self.video_writer() as writer:
                frames = Frames(writer, self.vtk, self.view, self.scene.solver.l0, self.gauges, self.discs)
                if self.ckpt is not None:
                    frames.resume(self.ckpt.progress, self.work, self.scene.name)
                simulate(sim, self.recorders, frames, self.schedule, self.series, progress,
                         self.save_checkpoint, stop, self.snapshots)
        except (SimulationFailure, Interrupted, OSError) as err:  # OSError: an output, a full disk
            progress.close()
            try:
                write_all_series(self.work, self.recorders, self.series)
            except OSError as unwritten:  # the checkpoint still holds the series
                err = err if isinstance(err, OSError) else unwritten
            raise stopped(err, sim, self.work) from None
        finally:
            if self.vtk is not None:
                self.vtk.close()
        # all threads' CPU time: with one thread it is the wall time a busy machine hides
        self.timing = {"wall_time_s": time.perf_counter() - t1, "cpu_time_s": time.process_time() - cpu1,
                       "build_time_s": self.build_s,
                       "time_to_first_step_s": seconds_since_process_start(sim.first_step_end)}
        progress.close()

    def video_writer(self):
        from .video import VideoWriter
        if self.args.no_video:
            return contextlib.nullcontext()
        return VideoWriter(self.work, self.scene.name, fps=self.args.fps)

    def save_checkpoint(self, series, state):
        from .checkpoint import save
        save(self.work / CHECKPOINTS, self.sim, self.description, series, state)

    def write(self, recovered_from=None):
        """The series, the final state if asked for, the reports and summary.json; returns the
        summary. ``recovered_from``: the checkpoint an unfinished run's outputs are written from
        (--recover), which summary.json then names as partial."""
        write_all_series(self.work, self.recorders, self.series)
        if self.args.final_state:
            write_final_state(self.work, self.sim)
        if recovered_from is None:
            summary = run_summary(self.sim, self.args, self.timing, self.ckpt.t if self.ckpt else None,
                                  self.packing)
            summary["partial"] = False
        else:  # the wall time of the run's lost part is not known
            timing = {"wall_time_s": None, "cpu_time_s": None, "build_time_s": self.build_s}
            summary = run_summary(self.sim, self.args, timing, None, self.packing)
            summary["partial"] = {"recovered_from": str(recovered_from), "simulated_time_s": self.sim.t,
                                  "duration_s": self.scene.duration}
        summary.update(report_series(self.sim, self.work, self.series, self.recorders))
        shots = self.schedule.finished("snapshots")
        if shots:
            summary["snapshots"] = snapshot_entries(shots, summary.get("entry"))
        write_summary(self.work, summary)
        return summary


def start_from_packing(scene, args):
    """For a scene with a packing run (packing.has_packing): its settled state (computed, or
    reused from the cache)."""
    from .packing import has_packing, packed_layout
    if not has_packing(scene):
        return None

    # up to packing.max_time: the pile usually comes to rest, and the packing ends, sooner
    progress = Progress(scene.packing.max_time, not args.quiet, label="packing")

    def report(t, steps, speed):
        progress.update(t, steps, f"RMS speed {speed:.4f} m/s")

    cache = args.cache if args.cache is not None else CACHE_DIR
    try:
        return packed_layout(scene, cache, arch=args.arch, threads=args.threads, progress=report)
    finally:
        progress.close()


def seconds_since_process_start(moment):
    """Seconds from this process's start to ``moment`` (a time.perf_counter()): the start-up a
    user waits through, imports and Taichi's kernels included. The start is field 22 of
    /proc/self/stat, in clock ticks since boot (10 ms). None where either is unknown."""
    started = affinity.stat_field(22)
    if moment is None or started is None or not hasattr(time, "CLOCK_BOOTTIME"):
        return None
    now = time.clock_gettime(time.CLOCK_BOOTTIME)
    return now - (time.perf_counter() - moment) - started / os.sysconf("SC_CLK_TCK")


def exit_without_teardown(code):
    """End the scene command's process with status ``code`` once everything is written,
    skipping the interpreter's teardown: freeing Taichi's JIT modules and every imported
    module's objects took 0.2 s of CPU of a one-step run's 2.9 s, and a finished run needs none
    of it. Taichi is reset first (that writes newly compiled kernels into its offline cache),
    the atexit handlers run and the output streams are flushed, as at a normal exit. Under a
    profiler or a tracer (cProfile, coverage), which write their data at the normal exit, the
    process exits normally."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        sys.exit(code)
    forget_earlier_runs()
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    exit_without_teardown(main())
