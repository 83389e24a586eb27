"""Speed against its targets, and against another revision: ``python -m taichi_dem_mps.bench speed``.

Every case is a whole process of the scene runner on one thread, what a user waits for, so a
revision is measured as it runs. ``--against REV`` exports REV from this git repository into a
temporary folder and runs each case alternately on it and on this tree (old, new, old, new ...):
this VM's speed swings by up to 4x from hour to hour, and a ratio taken within one interleaved
script survives that where an absolute figure does not. Each tree first runs every case once,
untimed, so that its packings and Taichi's kernel cache are warm.
"""

import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

TREE = Path(__file__).resolve().parent.parent
LANDSLIDE = "sediment_fluid_cobbles_gravel"  # every stage: sediment fluid, clasts, DEM


@dataclass(frozen=True)
class Case:
    """One row of the issue's table: a scene-runner command, the figure read from its run, and
    its target: a speed-up over the reference revision, or a time of its own (s)."""
    name: str
    argv: tuple
    # "wall_s": the whole process; "us_per_particle_step": inside the run; a summary.json key
    # (a revision that does not record it reads None)
    figure: str
    target_speedup: float | None = None
    target_s: float | None = None
    full_only: bool = False


CASES = (
    Case("landslide 5 s, balanced", (LANDSLIDE, "--duration", "5"), "wall_s", 2.7),
    Case("landslide 5 s, fast", (LANDSLIDE, "--duration", "5", "--preset", "fast"), "wall_s", 5.0),
    Case("landslide 5 s, paper", (LANDSLIDE, "--duration", "5", "--preset", "paper"), "wall_s", 2.5,
         full_only=True),
    Case("dam break l0 = 0.01", ("dam_break", "--duration", "0.5"), "us_per_particle_step", 4.0),
    Case("dam break l0 = 0.005", ("dam_break", "--duration", "0.25", "--l0", "0.005"), "us_per_particle_step"),
    Case("dam break l0 = 0.0025", ("dam_break", "--duration", "0.05", "--l0", "0.0025"), "us_per_particle_step",
         full_only=True),
    # warm caches: the target is 2 s from the process's start to its first step done
    Case("start-up to the first step", ("dam_break", "--duration", "0.001"), "time_to_first_step_s",
         target_s=2.0),
    Case("start-up, one step of dam break", ("dam_break", "--duration", "0.001"), "wall_s"),
)


def export_revision(rev, into):
    """REV's tracked files, as git has them, under ``into``; a ValueError naming REV if git cannot."""
    done = subprocess.run(["git", "-C", str(TREE), "archive", "--format=tar", rev], capture_output=True)
    if done.returncode != 0:
        raise ValueError(f"--against: git cannot export {rev!r}: {done.stderr.decode().strip()}")
    with tarfile.open(fileobj=io.BytesIO(done.stdout)) as tar:
        tar.extractall(into, filter="data")
    return Path(into)


def run_scene(tree, argv, out, work, timeout=None, env=()):
    """The scene runner from the package in ``tree`` (not the installed one) on ``argv``, its
    results in ``out``, its packings cached in ``work``, with the variables ``env`` set: the
    finished process."""
    cmd = [sys.executable, "-m", "taichi_dem_mps.scene", *argv, "--out", str(out), "--force", "--no-video",
           "--quiet", "--cache", str(work / "cache")]
    env = {**os.environ, **dict(env), "PYTHONPATH": str(tree)}
    return subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=timeout)


def run_case(tree, case, work, env=()):
    """One run of ``case`` from the package in ``tree``: its figure and its summary.json."""
    out = work / "out"
    t0 = time.perf_counter()
    done = run_scene(tree, (*case.argv, "--threads", "1"), out, work, env=env)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{case.name}: exit {done.returncode} from {tree}: {done.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return figure_of(case.figure, wall, summary), summary


def figure_of(kind, wall, summary):
    if kind == "wall_s":
        return wall
    if kind == "us_per_particle_step":
        particles = sum(summary["particles"].values())
        return 1e6 * summary["wall_time_s"] / (summary["steps"] * particles)
    return summary.get(kind)


def speedups(old, new):
    """Old over new per interleaved pair (every figure is a time): above 1, this tree is faster;
    None where a tree did not record the figure."""
    if None in old or None in new:
        return None
    return [o / n for o, n in zip(old, new)]


def spread(values):
    if None in values:
        return "not recorded"
    return f"{statistics.median(values):.3g} [{min(values):.3g}-{max(values):.3g}]"


def cpu_jiffies():
    """(steal, total) CPU time of every core since boot from /proc/stat, in clock ticks; None
    where the system has no such file."""
    try:
        values = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return (values[7] if len(values) == 8 else 0), sum(values)


class HostState:
    """What else the machine did over a case's timed runs: the 1-minute load average at the
    start of each (the bench's own run counts 1) and the share of CPU time the hypervisor gave
    to other guests (steal), which no load average inside this VM shows."""

    def __init__(self):
        self.loads = []
        self.start = cpu_jiffies()

    def sample(self):
        self.loads.append(os.getloadavg()[0])

    def describe(self):
        end = cpu_jiffies()
        parts = [f"load {min(self.loads):.1f}-{max(self.loads):.1f}"] if self.loads else []
        if self.start and end and end[1] > self.start[1]:
            parts.append(f"steal {100 * (end[0] - self.start[0]) / (end[1] - self.start[1]):.1f} %")
        return ", ".join(parts)


def verdict(case, ratios, new):
    if case.target_s is not None:
        return "met" if statistics.median(new) <= case.target_s else f"> {case.target_s:g} s"
    if case.target_speedup is None or ratios is None:
        return ""
    return "met" if statistics.median(ratios) >= case.target_speedup else f"< {case.target_speedup:g}x"


def chosen_cases(words, full):
    """The cases whose name holds one of ``words`` (every case for none), the long ones only
    with ``full``; an empty list, said on stderr, if none is."""
    cases = [c for c in CASES if (full or not c.full_only) and (not words or any(w in c.name for w in words))]
    if not cases:
        print(f"error: --cases: no case's name holds any of {words}; the cases: "
              f"{', '.join(c.name for c in CASES)}", file=sys.stderr)
    return cases


def bench_speed(args):
    from .bench import machine
    from .tradeoff import markdown_row
    cases = chosen_cases(args.cases, args.full)
    if not cases:
        return 2
    with tempfile.TemporaryDirectory(prefix="tdm-speed-") as tmp:
        tmp = Path(tmp)
        try:
            trees = {"new": TREE} | ({"old": export_revision(args.against, tmp / "rev")} if args.against else {})
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(f"# bench speed: {args.pairs} interleaved run(s) per tree and case, one thread each, "
              f"machine: {machine()}; reference: {args.against or 'none'}")
        work = {label: tmp / label for label in trees}
        for folder in work.values():
            folder.mkdir()
        for case in cases:  # untimed: packings and kernel caches warm
            for label, tree in trees.items():
                run_case(tree, case, work[label])
        print(markdown_row(["case", "figure", "this tree", "reference", "speed-up (median [range])",
                            "target", "verdict", "host"]))
        print(markdown_row(["---"] * 8), flush=True)
        profiled = None
        for case in cases:
            figures = {label: [] for label in trees}
            host = HostState()
            for _ in range(args.pairs):
                for label in ("old", "new"):
                    if label in trees:
                        host.sample()
                        figure, summary = run_case(trees[label], case, work[label])
                        figures[label].append(figure)
                        profiled = profiled or (summary if label == "new" else None)
            ratios = speedups(figures["old"], figures["new"]) if "old" in trees else None
            target = (f"<= {case.target_s:g} s" if case.target_s is not None else
                      f">= {case.target_speedup:g}x" if case.target_speedup else "")
            row = markdown_row([case.name, case.figure, spread(figures["new"]),
                                spread(figures["old"]) if "old" in trees else "", spread(ratios) if ratios else "",
                                target, verdict(case, ratios, figures["new"]), host.describe()])
            print(row, flush=True)
    print_profile(profiled)
    return 0


def print_profile(summary):
    """This tree's stages and CG iterations in its first timed run of the first case."""
    from .summary import format_profile
    print(f"\n# stages of {summary['scene']} ({summary['steps']} steps, "
          f"{summary['pressure_iterations_per_step']:.1f} CG iterations a step), this tree:")
    print(format_profile(summary["stage_profile"], summary["wall_time_s"]))


def bench_affinity(args):
    """``python -m taichi_dem_mps.bench affinity``: each case on one thread pinned to a core
    (affinity.py) and free (TDM_PIN=0), interleaved (free, pinned, free, pinned ...) after one
    untimed run of each, and the speed-up of pinning pair by pair."""
    from .bench import machine
    from .tradeoff import markdown_row
    cases = chosen_cases(args.cases, full=False)
    if not cases:
        return 2
    modes = {"free": {"TDM_PIN": "0"}, "pinned": {"TDM_PIN": "1"}}
    print(f"# bench affinity: {args.pairs} interleaved pair(s) a case, one thread, machine: {machine()}")
    print(markdown_row(["case", "figure", "free", "pinned", "speed-up (median [range])", "host"]))
    print(markdown_row(["---"] * 6), flush=True)
    with tempfile.TemporaryDirectory(prefix="tdm-affinity-") as tmp:
        work = Path(tmp)
        for case in cases:
            for env in modes.values():  # untimed: packings and kernel cache warm
                run_case(TREE, case, work, env)
            figures = {mode: [] for mode in modes}
            host = HostState()
            for _ in range(args.pairs):
                for mode, env in modes.items():
                    host.sample()
                    figures[mode].append(run_case(TREE, case, work, env)[0])
            print(markdown_row([case.name, case.figure, spread(figures["free"]), spread(figures["pinned"]),
                                spread(speedups(figures["free"], figures["pinned"])), host.describe()]), flush=True)
    return 0


# GPU readiness: each scene at each spacing on the device, for as many steps as give a steady
# figure without a long run (the landslide first settles its pile at that spacing).
GPU_SPACINGS = (0.01, 0.005, 0.0025, 0.00125)  # m
GPU_SCENES = (("dam_break", "0.1"), (LANDSLIDE, "0.2"))  # (scene, simulated seconds)
GPU_TIMEOUT_S = 1800  # a case that takes longer is reported as too slow, and the finer ones skipped


def check_device(arch):
    """Raises failures.BackendMissing unless Taichi starts on ``arch`` here."""
    from . import runtime
    runtime.init(arch)
    runtime.reset()


def gpu_case(scene, duration, l0, arch, work):
    """One run on the device: (particles, steps, particle-steps per second) or the reason it
    did not finish."""
    out = work / f"{scene}-{l0:g}"
    try:
        done = run_scene(TREE, (scene, "--l0", f"{l0:g}", "--duration", duration, "--arch", arch), out, work,
                         timeout=GPU_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return None, f"over {GPU_TIMEOUT_S} s"
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no message)"])[-1]
        return None, f"exit {done.returncode}: {last[:160]}"
    summary = json.loads((out / "summary.json").read_text())
    particles = sum(summary["particles"].values())
    return (particles, summary["steps"], particles * summary["steps"] / summary["wall_time_s"]), "ok"


def bench_gpu(args):
    """Each GPU scene at each spacing on ``args.arch``: particle-steps per second and the largest
    size that ran. Refuses at once where the device is missing."""
    from .bench import machine
    from .tradeoff import markdown_row
    check_device(args.arch)  # failures.BackendMissing: bench.main says so
    print(f"# bench gpu on {args.arch}, machine: {machine()}")
    print(markdown_row(["scene", "l0 (m)", "particles", "steps", "particle-steps/s", "status"]))
    print(markdown_row(["---"] * 6), flush=True)
    with tempfile.TemporaryDirectory(prefix="tdm-gpu-") as tmp:
        for scene, duration in GPU_SCENES:
            largest = None
            for l0 in args.l0:
                figures, status = gpu_case(scene, duration, l0, args.arch, Path(tmp))
                n, steps, rate = figures if figures else ("", "", None)
                print(markdown_row([scene, f"{l0:g}", n, steps, f"{rate:.3g}" if rate else "", status]), flush=True)
                if figures is None:
                    break  # a finer spacing needs more of what this one lacked
                largest = n
            print(f"# {scene}: largest that ran: {largest or 'none'} particles", flush=True)
    return 0


def ensemble_wall(workers, args, work):
    """Seconds for one whole ensemble command (every member run again) on ``workers``."""
    cmd = [sys.executable, "-m", "taichi_dem_mps.ensemble", args.scene, "--piles", str(args.piles),
           "--duration", str(args.duration), "--workers", str(workers), "--out", str(work / f"w{workers}"),
           "--cache", str(work / "cache"), "--rerun", "--quiet"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ensemble on {workers} workers: exit {done.returncode}: {done.stderr[-2000:]}")
    return time.perf_counter() - t0


def bench_ensemble(args):
    """``python -m taichi_dem_mps.bench ensemble``: members per hour on one worker and on
    ``--workers``, interleaved (1, W, 1, W ...) after one untimed run that settles the piles."""
    from .bench import machine
    print(f"# {machine()}; {args.piles} members of {args.scene}, {args.duration:g} s each, "
          f"one thread a member, {args.pairs} interleaved pairs")
    with tempfile.TemporaryDirectory(prefix="bench-ensemble-") as tmp:
        work = Path(tmp)
        ensemble_wall(args.workers, args, work)  # the piles and Taichi's kernel cache, untimed
        walls = {1: [], args.workers: []}
        for _ in range(args.pairs):
            for workers in walls:
                walls[workers].append(ensemble_wall(workers, args, work))
                print(f"  {workers} worker(s): {walls[workers][-1]:.1f} s", flush=True)
    rate = {w: [3600 * args.piles / s for s in v] for w, v in walls.items()}
    ratios = [a / b for a, b in zip(walls[1], walls[args.workers])]
    for w, r in rate.items():
        print(f"{w} worker(s): {statistics.median(r):7.0f} members/h (median; {min(r):.0f}-{max(r):.0f})")
    print(f"{args.workers} workers against 1: {statistics.median(ratios):.2f}x (median of pairs; "
          f"{min(ratios):.2f}-{max(ratios):.2f}); target 1.8x")
