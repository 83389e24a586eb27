"""The simulation: a particle store and the stages a scene needs, stepped in time.

One step (SPEC 5): explicit viscosity and gravity, neighbour search on r*, Koshizuka's collision
model, number density and free surface, pressure Poisson equation, pressure-gradient correction,
then (for scenes with bodies) the rigid projection and the DEM contact substeps.
The neighbour list built on r* is reused by the next step's explicit stage: particles move far
less than the list radius per step, and the operators apply their own cut-offs.
"""

import time
from collections import OrderedDict
from dataclasses import asdict

import numpy as np
import taichi as ti

from . import runtime
from .config import ConfigError
from .failures import SimulationFailure
from .geometry import build_layout
from .mps import MPSConstants, MPSStages
from .neighbours import CellList
from .particles import DUMMY, KIND_NAMES, WALL, WATER, SEDIMENT, BODY, Particles
from .interrupts import SolveStopped
from .pressure import PressureSolver
from .rheology import Rheology, non_newtonian
from .segments import WallSegments
from .wall_guard import WallGuard


class StepLimitError(SimulationFailure):
    """A fixed time step breaks a stability limit and the scene forbids adapting it."""


class BlowUp(SimulationFailure):
    """A particle went non-finite, faster than solver.max_speed, or out of the tank."""


# The density source corrects a particle by a share of l0 a step whatever the step is, so the
# velocity of that correction, and the stirring of water that should rest, grows as l0/dt: one
# l0/dt, one outcome, at every spacing tried (0.005-0.02 m). The limit is the largest ratio
# measured to hold settled still water at rest; at twice it the water stirs to ~0.2 m/s RMS
# within 0.3 s (tests/test_still_water.py; the measurements are in docs/validation.md).
DENSITY_SOURCE_LARGEST_L0_OVER_DT = 50.0  # m/s


def shortest_density_step(l0):
    """The shortest step (s) the density source holds still water at, at spacing l0 (m)."""
    return l0 / DENSITY_SOURCE_LARGEST_L0_OVER_DT


def short_step_warning(solver):
    """What to tell the user about a step too short for the density source (None if it is not):
    its correction velocity grows as l0/dt, and such a run stirs water that should be at rest."""
    shortest = shortest_density_step(solver.l0)
    # a step set at the limit itself (2e-4 s at l0 = 0.01 m) holds, however l0/50 rounds
    if solver.pressure_source != "density" or solver.dt >= shortest * (1 - 1e-9):
        return None
    return (f"warning: solver.dt = {solver.dt:.3g} s is below {shortest:.3g} s, the shortest step the "
            f"density source of the pressure equation holds still water at with l0 = {solver.l0:g} m "
            f"(l0/dt up to {DENSITY_SOURCE_LARGEST_L0_OVER_DT:g} m/s); expect the water to stir. Set "
            f"solver.pressure_source = \"mixed\" (with solver.relaxation about 0.01) for steps this short.")


class StageProfile:
    """Wall time and call count of each stage (CPU kernels run synchronously, so a
    perf_counter around the launch measures the work). A stage's first call also turns its
    kernels into machine code (from the offline cache's LLVM IR: in a 1 s landslide 0.56 s of
    the DEM stage's 0.99 s, 1.7 s of the run's 6.9 s over all stages), so that call is also kept
    apart, and the steady cost of a call is (seconds - first_call_s) / (calls - 1)."""

    def __init__(self):
        self.stages = OrderedDict()

    def run(self, name, fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        took = time.perf_counter() - t0
        entry = self.stages.setdefault(name, [0, 0.0, took])
        entry[0] += 1
        entry[1] += took
        return out

    def as_dict(self):
        return {name: {"calls": c, "seconds": round(s, 6), "first_call_s": round(first, 6)}
                for name, (c, s, first) in self.stages.items()}


class Simulation:
    def __init__(self, scene, arch="cpu", threads=None, layout=None, reserve=None):
        """``layout``: the particles to start from (default: the scene's own, built on its
        lattice; a packed layout from packing.py for scenes with gates). ``reserve``: a
        reserve.Reserve to keep room for clasts added during the run (drop_clast)."""
        self.scene = scene
        self.reserve = reserve
        s = scene.solver
        self.real = runtime.init(arch, s.precision, threads)
        self.arch = runtime.started_on()  # what --arch auto got
        self.layout = build_layout(scene) if layout is None else layout
        if reserve is not None:
            self.layout = reserve.extend(self.layout)
        lay = self.layout
        n = len(lay.kind)
        rho, mu = self.material_fields(lay)
        self.particles = Particles(n, self.real)
        self.particles.load(lay.x, lay.v, lay.kind, rho, mu, lay.body)
        self.constants = MPSConstants.for_spacing(s.l0, s.re_number_density, s.re_laplacian)
        # The grid spans the tank and room above it for splashes; anything beyond is clamped into
        # the edge cells. A moving particle beside or below it has escaped (watch_for_blow_up).
        height = lay.upper[1] - lay.lower[1]
        self.box = (lay.lower, (lay.upper[0], lay.upper[1] + 0.5 * height))
        self.cells = CellList(self.particles, *self.box, self.constants.re_lap, s.max_neighbours,
                              close_radius=s.collision_distance * s.l0)
        self.has_fluid = self.fluid_in(self.layout, scene.dem)
        self.rheology = self.build_rheology()
        self.mps = MPSStages(self.particles, self.cells, self.constants, scene.gravity,
                             s.collision_distance * s.l0, s.collision_restitution, self.box,
                             gradient=s.pressure_gradient, gradient_correction=s.gradient_correction,
                             laplacian=s.laplacian, rheology=self.rheology,
                             max_shift=s.max_correction_shift * s.l0)
        self.pressure = PressureSolver(self.particles, self.cells, self.mps, self.constants,
                                       s.compressibility, s.relaxation, s.pressure_tolerance,
                                       s.max_pressure_iterations, self.reference_density(lay),
                                       self.pressure_in_one_kernel(self.arch), s.pressure_source)
        self.mps.u_max[None] = 0.0  # the store starts at rest
        self.mps.close_rate[None] = 0.0
        self.walls = WallSegments(lay.wall_segments, self.real)
        self.wall_guard = WallGuard(self.particles, self.walls, s.l0)
        self.bodies, self.dem = self.build_solid_stages()
        self.dt = ti.field(self.real, ())
        # the step a stop interrupted inside its pressure solve: its dt as the step took it (a
        # float64, which self.dt in float32 is not), for the resumed step to end with
        self.stopped_step_dt = ti.field(ti.f64, ())
        self.t = 0.0
        self.steps = 0
        self.reduced_steps = 0
        self.warnings = [w for w in (short_step_warning(s),) if w]
        self.dt_min = float("inf")
        self.dt_max = 0.0
        self.pressure_iterations = 0
        self.rheology_iterations = 0
        self.profile = StageProfile()
        self.first_step_end = None  # time.perf_counter() when this process's first step ended
        self.profile.run("neighbour_search", self.cells.build)

    def build_solid_stages(self):
        """Rigid-body projection and DEM contacts, only for a scene that has bodies (or asks for
        DEM between sediment particles): others pay nothing for them."""
        from .dem import ETA_N, ETA_S, DEMContacts
        from .rigid import RigidBodies
        scene = self.scene
        d = scene.dem
        has_sediment = bool((self.layout.kind == SEDIMENT).any())
        n_bodies = self.layout.n_bodies
        if not n_bodies and self.reserve is None and not (d.sediment_contacts and has_sediment):
            return None, None
        bodies = None
        if n_bodies or self.reserve is not None:
            spare = 0 if self.reserve is None else self.reserve.bodies
            bodies = RigidBodies(self.particles, n_bodies, scene.solver.l0, self.real, spare)
            bodies.init_from_particles(
                () if self.reserve is None else self.reserve.pool(self.particles.n_particles))
        try:
            dem = DEMContacts(self.particles, bodies, self.cells, scene.solver.l0, k_n=d.k_n, k_s=d.k_s,
                              eta_n=ETA_N if d.eta_n is None else d.eta_n,
                              eta_s=ETA_S if d.eta_s is None else d.eta_s, mu_f=d.mu_f,
                              substeps=d.substeps, cohesion=d.cohesion, sediment=d.sediment_contacts,
                              walls=self.walls)
        except ValueError as err:
            raise ConfigError(f"dem: {err}") from None
        return bodies, dem

    def build_rheology(self):
        """The effective viscosity and implicit viscous step, only for a scene with a
        non-Newtonian fluid: not in a dry scene, whose sediment particles are DEM grains that the
        dry step never gives a viscous step (fluid_in)."""
        ids = non_newtonian(self.layout)
        if not len(ids) or not self.has_fluid:
            return None
        return Rheology(self.particles, self.cells, self.constants, self.layout, ids, self.scene.gravity)

    @staticmethod
    def fluid_in(layout, dem):
        """Whether the scene holds a fluid: water, or sediment fluid that is not a DEM grain
        (dem.sediment_contacts). A scene without one is dry: its solids meet only in the DEM, and
        air is no fluid to push them apart, so it runs no collision model, number density,
        pressure solve or pressure correction (SPEC 9: model only what a scene requires)."""
        kind = layout.kind
        return bool((kind == WATER).any() or ((kind == SEDIMENT).any() and not dem.sediment_contacts))

    def pressure_in_one_kernel(self, arch):
        """On a CPU the serial SSOR solve wins at every size measured: 2.0x faster than the
        parallel Jacobi kernels even at 24,192 particles on 2 cores (python -m
        taichi_dem_mps.bench mps --l0 0.0025 --pressure-solver ...). A GPU needs the parallel
        kernels."""
        choice = self.scene.solver.pressure_solver
        if choice == "auto":
            return arch == "cpu"
        return choice == "one_kernel"

    @staticmethod
    def material_fields(lay):
        n = len(lay.kind)
        rho = np.zeros(n)
        mu = np.zeros(n)
        for k, mat in enumerate(lay.materials):
            sel = lay.material == k
            rho[sel] = mat.density
            mu[sel] = mat.density * mat.viscosity
        fixed = lay.material < 0
        rho[fixed] = Simulation.reference_density(lay)
        return rho, mu

    @staticmethod
    def reference_density(lay):
        """Density a fixed wall stands for where two walls pair in the PPE: the lightest
        fluid's (walls next to heavier fluid pair with that fluid's own density)."""
        return min((m.density for m in lay.materials), default=1000.0)

    # ------------------------------------------------------------------ time step
    def stable_dt(self, u_max, close_rate):
        """The step to take now, from the scene's dt / Courant setting and the limits."""
        s = self.scene.solver
        dt = s.dt
        if s.courant > 0 and u_max > 0:
            dt = min(dt, s.courant * s.l0 / u_max)
        limit, why = self.step_limit(u_max, close_rate)
        if dt > limit:
            if not s.adapt_dt:
                raise StepLimitError(
                    f"solver.dt = {dt:.3g} s breaks the {why} ({limit:.3g} s at t = {self.t:.4f} s); "
                    f"lower solver.dt, set solver.courant, or allow solver.adapt_dt")
            dt = limit
            self.reduced_steps += 1
        return dt

    def step_limit(self, u_max, close_rate=0.0):
        """Largest stable step: Courant limit of the particle motion; the same fraction of the
        distance of the fastest-closing pair with fluid in it (close_rate, closing speed / r),
        because a pair closing head-on at r < l0 crosses in a step the single-particle limit
        allows, past the collision model, and its number density explodes (a water particle
        and a clast member 0.57 l0 apart closing at 4.2 m/s, at the fast preset's 1.5 ms, left
        the landslide tank at 300 m/s); and the explicit viscous limit lambda / (4 d nu_max)
        of the MPS Laplacian (forward Euler on a lattice whose largest eigenvalue is
        4 d nu / lambda), over the Newtonian materials: the others' viscous step is implicit
        (rheology.py)."""
        s = self.scene.solver
        limits = []
        if u_max > 0:
            limits.append((s.courant_limit * s.l0 / u_max, f"Courant limit {s.courant_limit:g}"))
        if close_rate > 0:
            limits.append((s.courant_limit / close_rate, f"Courant limit {s.courant_limit:g} of a closing pair"))
        nu_max = max((m.viscosity for m in self.layout.materials if m.newtonian), default=0.0)
        if nu_max > 0:
            limits.append((self.constants.lam / (4 * 2 * nu_max), "explicit viscous limit"))
        return min(limits, default=(float("inf"), ""))

    # ------------------------------------------------------------------ stepping
    def step(self):
        """One step. A stop asked for inside its pressure solve raises SolveStopped with the
        step half done (a checkpoint then holds it so); the next call, on this simulation or one
        the checkpoint is restored into, finishes that step."""
        run = self.profile.run
        if not self.has_fluid:
            return self.dry_step()
        if self.pressure.stopped_inside:
            dt = self.stopped_step_dt[None]
        else:
            dt = self.stable_dt(self.mps.u_max[None], self.mps.close_rate[None])
            self.dt[None] = dt
            if self.scene.solver.pressure_source == "hs_ecs":
                run("density_error", self.pressure.measure_start_of_step)
            if self.rheology is not None:
                self.rheology_iterations += run("rheology", self.rheology.step, self.dt)
            run("predict", self.mps.predict, self.dt)
            run("neighbour_search", self.cells.build)
            if self.scene.solver.collision_distance > 0:
                run("collision", self.mps.collide, self.dt)
            run("number_density", self.mps.compute_number_density, self.scene.solver.surface_beta)
        try:
            self.pressure_iterations += run("pressure_solve", self.pressure.solve, self.dt)
        except SolveStopped:
            self.stopped_step_dt[None] = dt
            raise
        if self.scene.solver.pressure_gradient == "constraint":
            run("dummy_pressure", self.mps.extrapolate_dummy_pressure, self.reference_density(self.layout))
        elif self.scene.solver.pressure_gradient == "cmps":
            run("minimum_pressure", self.mps.find_minimum_pressure)
        run("pressure_correction", self.mps.correct_by_pressure_gradient, self.dt)
        run("wall_guard", self.wall_guard.push_back)
        return self.finish_step(dt)

    def dry_step(self):
        """One step of a scene without fluid (fluid_in): gravity, the neighbour lists the DEM
        finds its partners in, then the rigid projection and the DEM contacts."""
        run = self.profile.run
        dt = self.stable_dt(self.mps.u_max[None], 0.0)
        self.dt[None] = dt
        run("predict", self.mps.predict, self.dt)
        run("neighbour_search", self.cells.build)
        run("watch_motion", self.mps.watch_motion)
        return self.finish_step(dt)

    def finish_step(self, dt):
        """The solid stages of a step whose particles the MPS stages have moved, then the clock
        and the blow-up watch."""
        run = self.profile.run
        if self.bodies is not None:
            run("rigid_projection", self.bodies.project, dt)
        if self.dem is not None:
            run("dem_contacts", self.dem.run, dt)
        self.t += dt
        self.steps += 1
        if self.first_step_end is None:
            self.first_step_end = time.perf_counter()
        self.watch_for_blow_up()
        self.dt_min = min(self.dt_min, dt)
        self.dt_max = max(self.dt_max, dt)
        return dt

    def watch_for_blow_up(self):
        limit = self.scene.solver.max_speed
        bad = self.mps.non_finite[None]
        u_max = self.mps.u_max[None]
        escaped = self.mps.escaped[None]
        if not bad and not escaped and u_max <= limit:
            return
        snap = self.particles.snapshot()
        speed = np.linalg.norm(snap["v"], axis=1)
        finite = np.isfinite(speed) & np.isfinite(snap["x"]).all(axis=1)
        cause = ("a step too long for the pressure solve or the DEM springs, particles squeezed "
                 "against a wall or a clast, or a material far outside the usual range: lower "
                 "solver.dt or solver.courant_limit")
        if bad:
            worst = np.flatnonzero(~finite)
            what = f"{bad} particles are not finite"
        elif escaped:
            (x0, y0), (x1, _) = self.box
            x = snap["x"]
            worst = np.flatnonzero(finite & ((x[:, 0] < x0) | (x[:, 0] > x1) | (x[:, 1] < y0)))
            what = (f"{escaped} particles left the tank [{x0:g}, {x1:g}] x [{y0:g}, inf) m "
                    f"(the walls' bounding box, open above)")
            cause = ("an opening in the walls (a side left open, or a wall thinner than its wall "
                     "and dummy layers), or particles shot through a wall by a step too long: "
                     "lower solver.dt or solver.courant_limit")
        else:
            worst = np.argsort(-np.where(finite, speed, 0))
            what = f"speed {u_max:.3g} m/s exceeds solver.max_speed = {limit:g} m/s"
        worst = worst[:5]
        who = ", ".join(f"#{i} ({KIND_NAMES[int(snap['kind'][i])]} at x = {snap['x'][i, 0]:.3f}, "
                        f"y = {snap['x'][i, 1]:.3f} m, {speed[i]:.3g} m/s)" for i in worst)
        raise BlowUp(f"step {self.steps}, t = {self.t:.4f} s: {what}; worst: {who}. Likely cause: {cause}")

    def advance_to(self, t_target, stop=lambda: False):
        """Step until t_target is reached or passed, or stop() is true: checked between steps,
        so an interrupted run ends on a whole step, and between the launches of a long pressure
        solve (SolveStopped: the step is left half done). Steps are never shortened to land on it:
        the density-error source scales with 1/dt^2, so a sudden shorter step kicks the
        pressure (measured: a halved step doubled the still-water bottom pressure)."""
        self.pressure.should_stop = stop  # heard between the pressure solve's launches too
        try:
            while self.t < t_target - 1e-9 * self.scene.solver.dt and not stop():
                self.step()
        finally:
            self.pressure.should_stop = lambda: False

    # ------------------------------------------------------------------ reporting
    def counts(self):
        kinds = self.layout.kind
        return {KIND_NAMES[k]: int((kinds == k).sum()) for k in (WATER, SEDIMENT, BODY, WALL, DUMMY)}

    def settings(self):
        return asdict(self.scene.solver)
