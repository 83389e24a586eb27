"""DEM contacts between the virtual discs (diameter l0) of solid particles, sub-stepped inside an
MPS step (paper eqs. 14-17, SPEC 5.7).

Who touches whom: a BODY particle touches BODY particles of other bodies and the walls; with
``sediment=True`` SEDIMENT particles also take part (the paper's 2003 uniform DEM-MPS) and then move
one by one under their contact forces. Walls are fixed; dummies, water and removed particles never
touch. Walls given as drawn segments (``walls``, a segments.WallSegments of the scene's layout) are
touched as those segments, a disc of radius l0/2 against a line: a slope on the lattice is a
staircase of wall particles, and against its particles clasts lock in the steps (measured: 10 of
the landslide's 25 cobbles stayed on its 20 degree slope for good, at mu_f = 0.3 < tan 20 deg).
The disc rests on a segment exactly where it rests on the wall particles below a flat wall
(centres l0 apart). Without segments, WALL particles are the partners.

Contact law, per pair (overlap ``delta = l0 - d``, normal ``n`` from i to j, tangent ``t = perp(n)``):
normal spring ``e_n = k_n delta`` (from the geometry: the paper's increment ``k_n dxi_n`` summed
exactly, without drift), normal dashpot ``d_n = eta_n d(delta)/dt``; tangential spring ``e_s``
accumulated from ``k_s dxi_s`` and kept per pair while the contact lasts, tangential dashpot
``d_s = eta_s dxi_s/dt``. Coulomb: ``|e_s| <= mu_f e_n``; while it slips the spring sits on the limit
and the tangential dashpot is off. No tension: ``f_n = max(e_n + d_n, 0)``, and the contact (with its
history) ends when the discs part. Cohesion (paper eq. 17, off by default): touching discs bond,
and a bond carries tension until the separation exceeds ``COHESION_BREAK`` l0; its Coulomb limit
is ``mu_f (e_n + k_n COHESION_BREAK l0)`` (the paper is silent; this is Mohr-Coulomb with the bond's
tensile strength as cohesion, so shear strength falls to zero exactly as the bond breaks). The
relative velocity is that of the disc surfaces at the contact point (midpoint of the centres),
so a body's spin enters, and the force acts there: torque about the body centre is
``q x f`` plus ``(d/2) f_s`` from the lever arm inside the disc.

Each particle sums the forces of its own contacts (a gather: no float atomics, and the two sides of
a pair compute the same numbers with opposite signs, so Newton's third law holds exactly). Each
body sums its members in a serial loop. Everything is therefore bit-reproducible across thread
counts, and the one-kernel and per-substep paths give identical results.

Time splitting. The MPS step has already moved every particle over the whole step with its final
velocity (``r = r_n + dt u``), and ``RigidBodies.project`` has made bodies rigid. The DEM stage
re-runs that step in ``substeps`` pieces: at substep time ``t_s`` a body sits at
``r_g - (dt - t_s) V0 + sum (V - V0) dt_dem`` (V0: its velocity when the stage began), i.e. on the
MPS path plus what the contacts have changed; sediment particles likewise. Without contacts the
stage is an exact identity. The contacts are thereby resolved with the DEM step (a body is not
first carried dt into a wall and then pushed back), and accuracy follows dt_dem, not dt_MPS.
The MPS step's velocity change (gravity, pressure) acts as one kick at the start of the stage;
the tangential springs still grow only by slip that happened (see ``contact_force_on``).

Candidates: once per MPS step each DEM particle collects, from the solver's ``CellList``, the
partners within ``(1 + margin [+ COHESION_BREAK]) l0``, and picks up the spring history of those it
already had (matched by partner id). Bodies must move less than ``margin`` l0 relative to each
other within one MPS step.
"""

import math

import numpy as np
import taichi as ti

from .failures import SimulationFailure
from .particles import BODY, SEDIMENT, WALL, is_solid_phase
from .rigid import cross2, spin_velocity, wrap_angle
from .segments import WallSegments

# Paper section 2(5): spring constants.
K_N = 1.0e6  # N/m
K_S = 1.0e5  # N/m
# The printed dashpots (1e5, 1e4 Ns/m) are a misprint (SPEC 6: zeta ~ 97, no rebound). ETA_N is
# calibrated on the paper's drop test (fig. 3, scenes/drop_test.toml, tests/test_drop_test.py): a
# 12-particle cluster of specific gravity 2.65 dropped in air onto a wall of MPS solid particles
# rebounds with e = 0.76. It lands on its two bottom members, so each contact carries 6 m
# (m = 0.265 kg/m): zeta = -ln e / sqrt(pi^2 + ln^2 e) = 0.087 at eta = 2 zeta sqrt(6 m k_n) = 219
# Ns/m. With the full solver (dt = 1 ms, 100 substeps, drop from 0.1 m) each bounce reads
# e = 0.76-0.77 at ETA_N = 220 (tests/test_drop_test.py).
# A single particle on a wall at this dashpot has zeta = 0.21 (e = 0.51): the restitution of a
# linear contact depends on the mass per contact, so small clasts rebound less.
RESTITUTION_TARGET = 0.76
ETA_N = 220.0  # Ns/m
ETA_S = ETA_N * K_S / K_N  # the paper's printed ratio eta_s/eta_n = k_s/k_n = 0.1
# The paper gives no friction coefficient; 0.5 (about 27 degrees) is a common DEM value for gravel.
MU_F = 0.5
SUBSTEPS = 100  # paper: dt_DEM = dt_MPS / 100 (far finer than needed: see suggest_substeps)
COHESION_BREAK = 0.1  # eq. 17: bonds break past 0.1 of the mean diameter
POINTS_PER_CONTACT = 30  # DEM steps per contact time: see suggest_substeps
# On the CPU all substeps run in one serial kernel below this many DEM particles, else each
# substep is two parallel kernels (and always on a GPU, where one thread would be hopeless).
# On 2 CPU threads one kernel wins at every size from 300 to 40,000 DEM particles: a kernel
# launch costs ~25 us, and the parallel loops gain nothing at 2 threads. The bound is the
# largest size tried.
SINGLE_KERNEL_BELOW = 40_000


def restitution_and_contact_time(k, eta, m_eff, tension=False):
    """Restitution e and contact time t_c of a head-on linear spring-dashpot contact.

    ``tension=True``: the textbook result, the force may pull and the contact lasts until the
    overlap returns to zero: ``e = exp(-pi zeta / sqrt(1 - zeta^2))``,
    ``t_c = pi / sqrt(k/m_eff (1 - zeta^2))``, ``zeta = eta / (2 sqrt(m_eff k))`` (no rebound when
    zeta >= 1). ``tension=False`` (this module's law): the contact ends when ``k delta + eta
    d(delta)/dt`` reaches zero, before the overlap does, so e is a little higher and t_c shorter
    (Schwager & Poeschel, Granular Matter 9, 465 (2007)); it rebounds at any damping.
    """
    w0 = math.sqrt(k / m_eff)
    beta = eta / (2.0 * m_eff)
    zeta = beta / w0
    if tension:
        if zeta >= 1.0:
            return 0.0, math.inf
        tc = math.pi / (w0 * math.sqrt(1.0 - zeta ** 2))
        return math.exp(-beta * tc), tc
    if zeta < 1.0:
        w = w0 * math.sqrt(1.0 - zeta ** 2)
        tc = (math.pi - math.atan2(2.0 * beta * w, w * w - beta * beta)) / w
        return math.exp(-beta * tc) * (beta / w * math.sin(w * tc) - math.cos(w * tc)), tc
    if zeta == 1.0:
        return math.exp(-2.0), 2.0 / beta
    w = w0 * math.sqrt(zeta ** 2 - 1.0)
    tc = math.atanh(2.0 * beta * w / (beta * beta + w * w)) / w
    return math.exp(-beta * tc) * (beta / w * math.sinh(w * tc) - math.cosh(w * tc)), tc


def dashpot_for_restitution(e, k, m_eff):
    """The dashpot that gives restitution e for one contact, textbook (tension-allowed) formula."""
    if not 0.0 < e <= 1.0:
        raise ValueError(f"e must be in (0, 1], got {e!r}")
    zeta = -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)
    return 2.0 * zeta * math.sqrt(m_eff * k)


def stable_substep(k, eta, m_eff):
    """Largest stable explicit (symplectic Euler) step of one spring-dashpot contact:
    ``(2/w0)(sqrt(1 + zeta^2) - zeta)``; 2 sqrt(m/k) undamped, 2 m/eta when heavily damped."""
    w0 = math.sqrt(k / m_eff)
    zeta = eta / (2.0 * math.sqrt(m_eff * k))
    return 2.0 / w0 * (math.sqrt(1.0 + zeta ** 2) - zeta)


def suggest_substeps(dt_mps, k_n, eta_n, m_eff, points_per_contact=POINTS_PER_CONTACT):
    """Substeps per MPS step so that a contact spans ``points_per_contact`` DEM steps.

    Use the smallest effective mass in the scene (two single particles: m/2). At 30 steps per
    contact the restitution of a grain bouncing on a wall is within 0.8 % of the exact contact's
    (worst over impact phases), and the contact time is resolved to one DEM step. 30 also sits
    ~19x below the single-contact stability limit, which leaves room for a particle squeezed by
    several contacts at once (their stiffnesses add up).
    """
    _, tc = restitution_and_contact_time(k_n, eta_n, m_eff)
    return max(1, int(math.ceil(dt_mps * points_per_contact / tc)))


def _check(name, value, ok, allowed):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and ok(value)):
        raise ValueError(f"{name} must be {allowed}, got {value!r}")


@ti.data_oriented
class DEMContacts:
    """DEM contact stage. Build after ``Particles.load`` and ``RigidBodies.init_from_particles``.

    Arguments: ``particles``; ``bodies`` (a RigidBodies, or None when there are no BODY particles);
    ``neighbours`` (the solver's CellList, rebuilt by the solver before each ``run``; its radius must
    cover the candidate radius); ``l0``; spring-dashpot ``k_n``, ``k_s`` (N/m), ``eta_n``, ``eta_s``
    (Ns/m); friction ``mu_f``; ``substeps`` per MPS step; ``cohesion`` (eq. 17 bonds); ``sediment``
    (SEDIMENT particles are DEM partners); ``max_contacts`` (candidate slots per particle);
    ``candidate_margin`` (in l0, see module doc); ``single_kernel`` (None: one serial kernel for
    all substeps on the CPU below SINGLE_KERNEL_BELOW DEM particles, else two parallel kernels
    per substep; both give bit-identical results).

    Methods: ``run(dt_mps)`` (one stage), ``reset()`` (forget all contacts, e.g. after loading a
    saved state), ``set_friction(mu_f)``. ``substeps`` may be changed between stages.

    Fields: ``active`` (DEM particle ids: body members in body order, a body pool's spare
    particles after them, then sediment particles),
    per (active particle, slot): ``partner``, ``spring_s`` (e_s, N), ``bonded``; ``n_candidates``;
    per active particle ``force`` / ``spin_torque`` of the last substep. Body contact force and
    torque of the last substep are left in ``bodies.force`` / ``bodies.torque``.
    """

    def __init__(self, particles, bodies, neighbours, l0, k_n=K_N, k_s=K_S, eta_n=ETA_N, eta_s=ETA_S,
                 mu_f=MU_F, substeps=SUBSTEPS, cohesion=False, sediment=False, max_contacts=16,
                 candidate_margin=0.5, single_kernel=None, walls=None):
        _check("l0", l0, lambda v: v > 0, "a finite length > 0 m")
        _check("k_n", k_n, lambda v: v > 0, "a finite stiffness > 0 N/m")
        _check("k_s", k_s, lambda v: v >= 0, "a finite stiffness >= 0 N/m")
        _check("eta_n", eta_n, lambda v: v >= 0, "a finite dashpot >= 0 Ns/m")
        _check("eta_s", eta_s, lambda v: v >= 0, "a finite dashpot >= 0 Ns/m")
        _check("mu_f", mu_f, lambda v: v >= 0, "a finite friction coefficient >= 0")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        if isinstance(max_contacts, bool) or not isinstance(max_contacts, (int, np.integer)) \
                or max_contacts < 1:
            raise ValueError(f"max_contacts must be an integer >= 1, got {max_contacts!r}")
        _check("candidate_margin", candidate_margin, lambda v: v >= 0, "a finite fraction of l0 >= 0")
        self.l0 = float(l0)
        self.k_n, self.k_s = float(k_n), float(k_s)
        self.eta_n, self.eta_s = float(eta_n), float(eta_s)
        # a field, not a constant compiled into the kernels, so that set_friction acts at once
        self.friction = ti.field(particles.real, ())
        self.substeps = int(substeps)
        self.cohesion = bool(cohesion)
        self.sediment = bool(sediment)
        self.max_contacts = int(max_contacts)
        self.candidate_radius = self.l0 * (1.0 + float(candidate_margin)
                                           + (COHESION_BREAK if self.cohesion else 0.0))
        if neighbours.radius < self.candidate_radius:
            raise ValueError(f"neighbours.radius ({neighbours.radius:.4g} m) must be at least the DEM "
                             f"candidate radius ({self.candidate_radius:.4g} m)")
        self.particles = particles
        self.bodies = bodies
        self.neighbours = neighbours
        real = particles.real

        kind = particles.kind.to_numpy()
        rho = particles.rho.to_numpy().astype(np.float64)
        n_body_particles = int((kind == BODY).sum())
        if n_body_particles and bodies is None:
            raise ValueError("bodies is None but there are BODY particles: pass their RigidBodies")
        self.has_bodies = bodies is not None
        # the pool of a RigidBodies with spare slots is in the member slots from the start: its
        # particles are REMOVED, so they find no partners, until add_body makes them members
        members = (bodies.members.to_numpy()[:bodies.n_member_slots] if self.has_bodies
                   else np.zeros(0, int))
        if self.has_bodies and bodies.n_members != n_body_particles:
            raise ValueError("bodies were initialised for other particles: call "
                             "bodies.init_from_particles() after loading")
        grains = np.flatnonzero(kind == SEDIMENT) if self.sediment else np.zeros(0, int)
        active = np.concatenate([members, grains]).astype(np.int32)
        if active.size == 0:
            raise ValueError("no DEM particles: need BODY particles, or SEDIMENT with sediment=True")
        self.n_members = int(members.size)
        self.n_active = int(active.size)
        self.n_bodies = bodies.n_bodies if self.has_bodies else 0
        on_cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        self.single_kernel = (on_cpu and self.n_active < SINGLE_KERNEL_BELOW if single_kernel is None
                              else bool(single_kernel))
        # smallest pair effective mass: two single particles of the lightest DEM material
        m_eff = 0.5 * float(rho[active].min()) * self.l0 ** 2
        self.stable_dt = min(stable_substep(self.k_n, self.eta_n, m_eff),
                             stable_substep(self.k_s, self.eta_s, m_eff) if self.k_s > 0 else math.inf)
        self.m_eff_min = m_eff

        na, mc = self.n_active, self.max_contacts
        self.active = ti.field(ti.i32, na)
        self.active.from_numpy(active)
        self.partner = ti.field(ti.i32, (na, mc))
        self.spring_s = ti.field(real, (na, mc))
        self.bonded = ti.field(ti.i32, (na, mc))
        self.old_partner = ti.field(ti.i32, (na, mc))
        self.old_spring_s = ti.field(real, (na, mc))
        self.old_bonded = ti.field(ti.i32, (na, mc))
        self.n_candidates = ti.field(ti.i32, na)
        self.force = ti.Vector.field(2, real, na)
        self.spin_torque = ti.field(real, na)
        # state at the start of the stage; for bodies in the body fields, for grains here
        self.x_start = ti.Vector.field(2, real, na)
        self.v_start = ti.Vector.field(2, real, na)
        self.dx = ti.Vector.field(2, real, na)
        nbf = max(self.n_bodies, 1)
        self.vel_start = ti.Vector.field(2, real, nbf)
        self.omega_start = ti.field(real, nbf)
        self.dcom = ti.Vector.field(2, real, nbf)
        self.dangle = ti.field(real, nbf)
        self.com_now = ti.Vector.field(2, real, nbf)
        # velocities over the last drift of the previous stage (see contact_force_on)
        self.carried_v = ti.Vector.field(2, real, particles.n_particles)
        self.carried_omega = ti.field(real, nbf)
        self.walls = walls if walls is not None else WallSegments(None, real)  # the walls as drawn
        ns = max(self.walls.n, 1)
        self.seg_spring = ti.field(real, (na, ns))  # tangential spring against each segment
        self.seg_near = ti.field(ti.i32, (na, ns))  # within the candidate radius this MPS step
        # [0]: candidate pairs this step, [1]: worst slot overflow
        self.counts = ti.field(ti.i32, 2)
        self.friction[None] = float(mu_f)
        self.reset()

    @property
    def mu_f(self):
        return float(self.friction[None])

    def set_friction(self, mu_f):
        """Coulomb friction coefficient from the next substep on (contact history kept)."""
        _check("mu_f", mu_f, lambda v: v >= 0, "a finite friction coefficient >= 0")
        self.friction[None] = float(mu_f)

    def reset(self):
        """Forget every contact (springs, bonds) and take the particles' current velocities as
        the last drift's: for a fresh start or after loading a saved state."""
        self.n_candidates.fill(0)
        self.seg_spring.fill(0)
        self.seg_near.fill(0)
        self.no_contacts()

    # ---------------------------------------------------------------- per-pair physics

    @ti.func
    def is_partner(self, i, j):
        kj = self.particles.kind[j]
        ok = kj == WALL and ti.static(self.walls.n == 0)
        if kj == BODY:
            ok = self.particles.body[j] != self.particles.body[i]
        if ti.static(self.sediment):
            if kj == SEDIMENT:
                ok = True
        return ok

    @ti.func
    def surface_velocity(self, i, c, carried):
        """Velocity of particle i's disc surface at the point c. ``carried``: the velocity that
        carried it over the last drift (the end of the previous stage) instead of the current one."""
        v = ti.Vector([0.0, 0.0])
        w = ti.cast(0.0, self.particles.real)
        kind = self.particles.kind[i]
        if kind != WALL:
            v = self.carried_v[i] if carried else self.particles.v[i]
        if ti.static(self.has_bodies):
            if kind == BODY:
                b = self.particles.body[i]
                w = self.carried_omega[b] if carried else self.bodies.omega[b]
        return v + spin_velocity(w, c - self.particles.x[i])

    @ti.func
    def spring_dashpot(self, delta, closing_rate, slip_rate, displacement_s, spring_s, bonded):
        """Normal and tangential force on particle i, and the new tangential spring."""
        e_n = self.k_n * delta
        f_n = e_n + self.eta_n * closing_rate
        strength = 0.0
        if bonded:
            strength = self.k_n * COHESION_BREAK * self.l0
        else:
            f_n = ti.max(f_n, 0.0)
        limit = self.friction[None] * ti.max(e_n + strength, 0.0)
        e_s = spring_s + self.k_s * displacement_s
        f_s = e_s + self.eta_s * slip_rate
        if ti.abs(e_s) > limit:
            e_s = ti.math.sign(e_s) * limit
            f_s = e_s
        return f_n, f_s, e_s

    @ti.func
    def contact_force_on(self, k, dt, first):
        """Sum of the contact forces on active particle k (and torque about its own centre).

        The tangential spring grows by the slip since the last evaluation. In the first substep
        that slip was made at the previous stage's final velocities: the MPS step has since changed
        the velocities (gravity, pressure), but not where the particles were; counting the new
        velocity over the last drift would feed k_s g dt_MPS dt_DEM into every spring each step,
        and a body at rest would creep at g dt_DEM."""
        i = self.active[k]
        xi = self.particles.x[i]
        f = ti.Vector([0.0, 0.0])
        torque = 0.0
        for s in range(self.n_candidates[k]):
            j = self.partner[k, s]
            xj = self.particles.x[j]
            r = xj - xi
            d = r.norm()
            delta = self.l0 - d
            bonded = self.bonded[k, s]
            touching = delta > 0.0
            if ti.static(self.cohesion):
                touching = touching or (bonded == 1 and delta > -COHESION_BREAK * self.l0)
            if touching:
                n = r / d
                t = ti.Vector([-n[1], n[0]])
                c = 0.5 * (xi + xj)
                rel = self.surface_velocity(j, c, False) - self.surface_velocity(i, c, False)
                slipped = rel
                if first:
                    slipped = self.surface_velocity(j, c, True) - self.surface_velocity(i, c, True)
                if ti.static(self.cohesion):
                    bonded = 1
                f_n, f_s, e_s = self.spring_dashpot(delta, -rel.dot(n), rel.dot(t), slipped.dot(t) * dt,
                                                    self.spring_s[k, s], bonded)
                self.spring_s[k, s] = e_s
                self.bonded[k, s] = bonded
                f += -f_n * n + f_s * t
                torque += 0.5 * d * f_s
            else:
                self.spring_s[k, s] = 0.0
                self.bonded[k, s] = 0
        if ti.static(self.walls.n > 0):
            for g in range(self.walls.n):
                if self.seg_near[k, g]:
                    fg, tg = self.segment_force_on(k, i, g, dt, first)
                    f += fg
                    torque += tg
        self.force[k] = f
        self.spin_torque[k] = torque

    @ti.func
    def segment_force_on(self, k, i, g, dt, first):
        """Contact of particle i's disc (radius l0/2) with wall segment g: the same
        spring-dashpot law, overlap l0/2 - distance. A disc sunk more than l0/2 behind a face is
        on the wall's far side and does not touch it (thin walls such as a gate have two faces)."""
        xi = self.particles.x[i]
        d, n, q = self.walls.gap(xi, g)
        delta = 0.5 * self.l0 - d
        f = ti.Vector([0.0, 0.0])
        torque = 0.0
        if delta > 0.0 and d > -0.5 * self.l0:
            t = ti.Vector([-n[1], n[0]])
            rel = -self.surface_velocity(i, q, False)
            slipped = rel
            if first:
                slipped = -self.surface_velocity(i, q, True)
            f_n, f_s, e_s = self.spring_dashpot(delta, -rel.dot(n), rel.dot(t), slipped.dot(t) * dt,
                                                self.seg_spring[k, g], 0)
            self.seg_spring[k, g] = e_s
            f = -f_n * n + f_s * t
            torque = d * f_s
        else:
            self.seg_spring[k, g] = 0.0
        return f, torque

    # ---------------------------------------------------------------- per-body / per-grain motion

    @ti.func
    def place_body(self, b, remaining):
        """Body b at the stage time ``dt - remaining`` (see module doc)."""
        centre = self.bodies.com[b] + self.dcom[b] - remaining * self.vel_start[b]
        angle = self.bodies.angle[b] + self.dangle[b] - remaining * self.omega_start[b]
        self.com_now[b] = centre
        self.bodies.place_at(b, centre, angle)

    @ti.func
    def kick_body(self, b, dt):
        centre = self.com_now[b]
        f = ti.Vector([0.0, 0.0])
        torque = 0.0
        for m in range(self.bodies.member_start[b], self.bodies.member_start[b + 1]):
            fm = self.force[m]  # active index m is member slot m
            f += fm
            torque += cross2(self.particles.x[self.active[m]] - centre, fm) + self.spin_torque[m]
        self.bodies.force[b] = f
        self.bodies.torque[b] = torque
        self.bodies.kick(b, dt)
        self.dcom[b] += (self.bodies.vel[b] - self.vel_start[b]) * dt
        self.dangle[b] += (self.bodies.omega[b] - self.omega_start[b]) * dt

    @ti.func
    def place_grain(self, k, remaining):
        i = self.active[k]
        self.particles.x[i] = self.x_start[k] + self.dx[k] - remaining * self.v_start[k]

    @ti.func
    def kick_grain(self, k, dt):
        i = self.active[k]
        self.particles.v[i] += self.force[k] / (self.particles.rho[i] * self.l0 * self.l0) * dt
        self.dx[k] += (self.particles.v[i] - self.v_start[k]) * dt

    @ti.func
    def place_all(self, remaining):
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.place_body(b, remaining)
        for k in range(self.n_members, self.n_active):
            self.place_grain(k, remaining)

    @ti.func
    def forces_at(self, dt, remaining, first):
        """Place every DEM particle at stage time ``dt_mps - remaining``, then its contact forces."""
        self.place_all(remaining)
        for k in range(self.n_active):
            self.contact_force_on(k, dt, first)

    @ti.func
    def kick_all(self, dt):
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.kick_body(b, dt)
        for k in range(self.n_members, self.n_active):
            self.kick_grain(k, dt)

    @ti.func
    def finish(self):
        """Members and grains at the end of the step; bodies commit their contact displacement."""
        self.place_all(0.0)
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.bodies.com[b] = self.com_now[b]
                self.bodies.angle[b] = wrap_angle(self.bodies.angle[b] + self.dangle[b])
        self.remember_carried()

    @ti.func
    def remember_carried(self):
        for k in range(self.n_active):
            i = self.active[k]
            self.carried_v[i] = self.particles.v[i]
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.carried_omega[b] = self.bodies.omega[b]

    # ---------------------------------------------------------------- kernels

    @ti.kernel
    def begin_stage(self):
        """Collect candidates (carrying spring history over by partner id) and record the state
        the MPS step left, which the substeps replay."""
        self.counts[0] = 0
        self.counts[1] = 0
        r2 = self.candidate_radius * self.candidate_radius
        for k in range(self.n_active):
            i = self.active[k]
            n_old = self.n_candidates[k]
            for s in range(n_old):
                self.old_partner[k, s] = self.partner[k, s]
                self.old_spring_s[k, s] = self.spring_s[k, s]
                self.old_bonded[k, s] = self.bonded[k, s]
            count = 0
            kind = self.particles.kind[i]
            if is_solid_phase(kind):  # not a pool particle (REMOVED) in a member slot
                xi = self.particles.x[i]
                for c in range(self.neighbours.nbr_count[i]):
                    j = self.neighbours.nbr[i, c]
                    r = self.particles.x[j] - xi
                    if r.dot(r) < r2 and self.is_partner(i, j):
                        if count < self.max_contacts:
                            spring = 0.0
                            bonded = 0
                            for s in range(n_old):
                                if self.old_partner[k, s] == j:
                                    spring = self.old_spring_s[k, s]
                                    bonded = self.old_bonded[k, s]
                            self.partner[k, count] = j
                            self.spring_s[k, count] = spring
                            self.bonded[k, count] = bonded
                        count += 1
            if count > self.max_contacts:
                ti.atomic_max(self.counts[1], count)
                count = self.max_contacts
            self.n_candidates[k] = count
            ti.atomic_add(self.counts[0], count)
            if ti.static(self.walls.n > 0):
                reach = self.candidate_radius - 0.5 * self.l0
                for g in range(self.walls.n):
                    d, _, _ = self.walls.gap(self.particles.x[i], g)
                    near = 1 if is_solid_phase(kind) and d < reach and d > -0.5 * self.l0 else 0
                    if not near:
                        self.seg_spring[k, g] = 0.0
                    self.seg_near[k, g] = near
                    ti.atomic_add(self.counts[0], near)
        for k in range(self.n_members, self.n_active):
            i = self.active[k]
            self.x_start[k] = self.particles.x[i]
            self.v_start[k] = self.particles.v[i]
            self.dx[k] = ti.Vector([0.0, 0.0])
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.vel_start[b] = self.bodies.vel[b]
                self.omega_start[b] = self.bodies.omega[b]
                self.dcom[b] = ti.Vector([0.0, 0.0])
                self.dangle[b] = 0.0

    @ti.kernel
    def substeps_in_one_kernel(self, dt: float, substeps: int):
        # one thread, no launches between substeps: for few particles launches cost more than work
        ti.loop_config(serialize=True)
        for s in range(substeps):
            self.forces_at(dt, ti.cast(substeps - s, self.particles.real) * dt, s == 0)
            self.kick_all(dt)
        self.finish()

    @ti.kernel
    def contact_forces(self, dt: float, n_remaining: int, first: int):
        self.forces_at(dt, ti.cast(n_remaining, self.particles.real) * dt, first)

    @ti.kernel
    def kick(self, dt: float):
        self.kick_all(dt)

    @ti.kernel
    def end_stage(self):
        self.finish()

    @ti.kernel
    def no_contacts(self):
        """A stage in which nothing touches: zero contact forces, velocities carried as they are."""
        for k in range(self.n_active):
            self.force[k] = ti.Vector([0.0, 0.0])
            self.spin_torque[k] = 0.0
        if ti.static(self.has_bodies):
            for b in range(self.bodies.live[None]):
                self.bodies.force[b] = ti.Vector([0.0, 0.0])
                self.bodies.torque[b] = 0.0
        self.remember_carried()

    # ---------------------------------------------------------------- driver

    def run(self, dt_mps):
        """One DEM stage over an MPS step of dt_mps: call after the MPS step and
        ``bodies.project(dt_mps)``, with ``neighbours`` built during that step."""
        dt = float(dt_mps) / self.substeps
        if not dt <= self.stable_dt:
            need = int(math.ceil(float(dt_mps) / self.stable_dt))
            raise DEMStepError(
                f"substeps={self.substeps} gives a DEM step of {dt:.3g} s, above the stability limit "
                f"{self.stable_dt:.3g} s of k_n={self.k_n:g} N/m on m_eff={self.m_eff_min:.3g} kg/m: "
                f"use substeps >= {need} (suggest_substeps gives "
                f"{suggest_substeps(dt_mps, self.k_n, self.eta_n, self.m_eff_min)})")
        self.begin_stage()
        n_pairs, worst = self.counts[0], self.counts[1]  # two scalar reads: far cheaper than to_numpy
        if worst:
            raise ContactOverflow(
                f"a DEM particle has {worst} partners within {self.candidate_radius:.4g} m, more than "
                f"max_contacts={self.max_contacts}")
        if n_pairs == 0:  # nothing can touch: the substeps would be the identity
            self.no_contacts()
            return
        if self.single_kernel:
            self.substeps_in_one_kernel(dt, self.substeps)
        else:
            for s in range(self.substeps):
                self.contact_forces(dt, self.substeps - s, int(s == 0))
                self.kick(dt)
            self.end_stage()


class DEMStepError(SimulationFailure, ValueError):
    """The DEM substep is past the contact's stability limit (dem.substeps too few)."""


class ContactOverflow(SimulationFailure):
    pass
