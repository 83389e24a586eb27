"""When a run samples, renders and checkpoints, and the loop that steps it there.

Outputs are due at simulated times (the output interval, the frame rate, the snapshots and
checkpoints the scene asks for), not at step counts, so they do not move with the time step.
"""

import math
import sys
import time

from .interrupts import SolveStopped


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

    def finished(self, name):
        """The times of ``name`` done so far."""
        return self.times[name][:self.done[name]]

    def outputs_pending(self):
        return any(self.done[n] < len(self.times[n]) for n in ("samples", "frames", "snapshots"))

    def next_time(self):
        return min(times[self.done[n]] for n, times in self.times.items() if self.done[n] < len(times))


def initial_series(sim, recorders):
    """Every recorder's first sample, at t = 0: {name: rows}."""
    snap = sim.particles.snapshot()
    return {r.name: [r.sample(0.0, snap)] for r in recorders}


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
        try:
            sim.advance_to(schedule.next_time(), stop)
        except SolveStopped:  # a stop inside a long pressure solve: the checkpoint keeps it half done
            save_checkpoint(series, {"done": schedule.done, **frames.state()})
            stop.raise_if_asked()
            raise
        snap = sim.particles.snapshot()
        progress.update(sim.t, sim.steps)


class Progress:
    """Where a run (or its packing: ``label``) is: simulated time, steps per second, ETA. On a
    terminal a tqdm bar; otherwise (a log file, CI, a batch job) a plain line at every tenth of
    the run or every LOG_EVERY_S seconds, whichever comes first, so a log shows a long run is
    alive. ``detail`` adds to either (the packing's RMS speed)."""

    LOG_EVERY_S = 30.0  # a choice: a few lines a minute at most

    def __init__(self, total, enabled, t_start=0.0, steps_start=0, label=""):
        self.total = total
        # where the run (or its resumed part) began, so rates count only this process's work
        self.t_start = t_start
        self.steps_start = steps_start
        self.enabled = enabled
        self.label = label
        self.start = time.perf_counter()
        self.last = 0.0
        self.next_tenth = 1
        self.terminal = sys.stderr.isatty()
        self.bar = None  # opened at the first update: a packing read from the cache shows none

    def update(self, t, steps, detail=""):
        if not self.enabled:
            return
        now = time.perf_counter()
        rate = (steps - self.steps_start) / max(now - self.start, 1e-9)
        if self.terminal:
            if self.bar is None:
                from tqdm import tqdm
                self.bar = tqdm(total=self.total, initial=self.t_start, desc=self.label or None, file=sys.stderr,
                                dynamic_ncols=True, bar_format="{l_bar}{bar}| t = {n:.3f} / {total:.3f} s "
                                                               "[{elapsed}<{remaining}{postfix}]")
            self.bar.set_postfix_str(f"{rate:.1f} steps/s{detail and ', ' + detail}", refresh=False)
            self.bar.update(min(t, self.total) - self.bar.n)
            return
        share = (t - self.t_start) / max(self.total - self.t_start, 1e-300)
        if share * 10 >= self.next_tenth or now - max(self.last, self.start) >= self.LOG_EVERY_S:
            self.last = now
            self.next_tenth = int(share * 10) + 1
            print(self.line(t, rate, now, detail), file=sys.stderr, flush=True)

    def line(self, t, rate, now, detail):
        done = t - self.t_start
        eta = max((now - self.start) * (self.total - t) / done, 0.0) if done > 0 else float("nan")
        return (f"{self.label + ': ' if self.label else ''}t = {t:7.3f} / {self.total:.3f} s  "
                f"{rate:7.1f} steps/s  ETA {eta:6.1f} s{detail and '  ' + detail}")

    def close(self):
        if self.bar is not None:
            self.bar.close()
