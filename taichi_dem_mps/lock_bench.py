"""``python -m taichi_dem_mps.bench lock-exchange``: scenes/lock_exchange.toml swept over the
current's Reynolds number Re = U H / nu, at a fixed depth in particles.

The theory (references.lock_exchange_froude) is inviscid; a real current slows as Re falls. The
landslide's viscosity puts the shipped scene at Re = 659. Each run is the shipped scene scaled
to a depth H (similarity.scaled_scene: lengths by H over the scene's, times by the square root
of it), with the fluids' own properties (the water's viscosity and compressibility) kept and
the heavy fluid's viscosity set, so that the front can be read against Re alone.
"""

import math
from dataclasses import replace

from .cli import positive_float, positive_int
from .config import load_scene
from .references import lock_exchange_froude
from .similarity import scaled_scene

BASE = "lock_exchange"
DEPTHS = (0.1,)
VISCOSITIES = (1e-4, 3e-5, 1e-5, 1e-6)  # m^2/s: the landslide's down to water's
ROWS = 20  # particles over H: the fast suite's watery current, 7.6 % slow at water's viscosity


def lock_exchange_scene(depth, viscosity, rows=ROWS):
    """The shipped lock exchange scaled to a current ``depth`` (m) deep, ``rows`` particles over
    it, the heavy fluid at kinematic ``viscosity`` (m^2/s); the water as in the scene."""
    shipped = load_scene(BASE)
    heavy = shipped.output.current.material
    scene = scaled_scene(shipped, depth / shipped.output.current.depth)
    materials = {**shipped.materials, heavy: replace(shipped.materials[heavy], viscosity=viscosity)}
    scene = replace(scene, materials=materials, name=f"{BASE}_H{depth:g}_nu{viscosity:g}")
    return scene.with_solver(l0=depth / rows, compressibility=shipped.solver.compressibility)


def reynolds(scene):
    """U H / nu of the heavy fluid, with U the theory's front speed."""
    current = scene.output.current
    heavy = scene.materials[current.material]
    gamma = min(m.density for m in scene.materials.values()) / heavy.density
    u = lock_exchange_froude(gamma)[1] * math.sqrt(math.hypot(*scene.gravity) * (1 - gamma) * current.depth)
    return u * current.depth / heavy.viscosity


def run_current(scene):
    """Runs the scene on one thread from its lattice (the lock exchange settles nothing first);
    its front's Froude number (summary.report_current) with the run's CPU seconds, or the
    failure's message."""
    from .diagnostics import CurrentFront
    from .pressure_bench import run_recorded
    from .scene import forget_earlier_runs
    from .summary import report_current
    forget_earlier_runs()
    cpu, _, rows, failure = run_recorded(scene, None, lambda sim: CurrentFront(sim, scene.output.current))
    if failure is not None:
        return failure
    return {**report_current(scene, rows, math.hypot(*scene.gravity)), "cpu_s": cpu}


def bench_lock_exchange(args):
    print(f"# {BASE} scaled to depth H, {args.rows} particles over H, the heavy fluid's viscosity "
          f"nu, the water as in the scene; lengths by H over the scene's, times by its square root; "
          f"one thread")
    header = ("H_m", "l0_m", "nu_m2_s", "Re", "front_m_s", "Fr", "theory", "ratio", "cpu_s")
    print(" ".join(f"{h:>11}" for h in header), flush=True)
    for depth in args.depth:
        for nu in args.viscosity:
            scene = lock_exchange_scene(depth, nu, args.rows)
            got = run_current(scene)
            head = (depth, scene.solver.l0, nu, reynolds(scene))
            cells = " ".join(f"{v:>11.4g}" for v in head)
            if isinstance(got, str) or got["froude"] is None:
                print(f"{cells} {got if isinstance(got, str) else 'no front speed'}", flush=True)
                continue
            row = (got["front_speed_m_s"], got["froude"], got["theory_froude"], got["ratio"], got["cpu_s"])
            print(cells + " " + " ".join(f"{v:>11.4g}" for v in row), flush=True)


def add_parser(sub):
    p = sub.add_parser("lock-exchange", help="the lock exchange swept over its Reynolds number (lock_bench.py)")
    p.add_argument("--depth", type=positive_float, nargs="+", default=list(DEPTHS), help="current depths H (m)")
    p.add_argument("--viscosity", type=positive_float, nargs="+", default=list(VISCOSITIES),
                   help="the heavy fluid's kinematic viscosities (m^2/s)")
    p.add_argument("--rows", type=positive_int, default=ROWS, help=f"particles over H (default {ROWS})")
    return p
