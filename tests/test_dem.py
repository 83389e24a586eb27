"""DEM contacts: the contact law against its analytic solution, Coulomb friction on an incline,
conservation in collisions, cohesion, the two kernel paths, and parameter checks.

No fluid here: a stand-in for the MPS step (gravity, then ``x += dt v`` for moving particles) is
followed by the real projection and DEM stage, in the solver's order. Each experiment runs once
per precision (module fixtures) and several tests read it: every new set of fields means new
kernels to compile, which is most of this file's run time.
"""

import math

import numpy as np
import pytest
import taichi as ti

from taichi_dem_mps import dem, runtime
from taichi_dem_mps.neighbours import CellList
from taichi_dem_mps.particles import BODY, SEDIMENT, WALL, Particles
from taichi_dem_mps.rigid import RigidBodies, compact_cluster, shape_from_mask

# The precision fixture starts Taichi for the module and its labs' fields live across tests
# (tests/conftest.py).
KEEPS_TAICHI_FIELDS = True

L0 = 0.01
RHO = 2650.0
M = RHO * L0 ** 2
G = 9.81


@pytest.fixture(scope="module", params=["float64", "float32"])
def precision(request):
    runtime.init(precision=request.param)
    yield request.param
    runtime.reset()


class Lab:
    """Particles, bodies, cell list and DEM stage, stepped like the solver would."""

    def __init__(self, precision, x, v, kind, body, gravity=(0.0, 0.0), max_neighbours=64, **dem_args):
        self.real = runtime.init(precision=precision)
        self.np_real = np.float64 if precision == "float64" else np.float32
        x = np.asarray(x, float)
        n = len(x)
        self.particles = Particles(n, self.real)
        self.particles.load(x, v, kind, np.full(n, RHO), np.full(n, 1e-3), body)
        n_bodies = int(np.max(body)) + 1
        self.bodies = RigidBodies(self.particles, n_bodies, L0, self.real) if n_bodies else None
        if self.bodies:
            self.bodies.init_from_particles()
        span = x.max(0) - x.min(0)
        self.cells = CellList(self.particles, x.min(0) - 0.1 - span, x.max(0) + 0.1 + span, 3.1 * L0,
                              max_neighbours)
        self.cells.build()
        self.dem = dem.DEMContacts(self.particles, self.bodies, self.cells, L0, **dem_args)
        self.gravity = ti.Vector(list(gravity))
        particles, g = self.particles, self.gravity

        @ti.kernel
        def stand_in_mps_step(dt: float):
            for i in particles.x:
                k = particles.kind[i]
                if k == BODY or k == SEDIMENT:
                    particles.v[i] += g * dt
                    particles.x[i] += dt * particles.v[i]

        self.stand_in_mps_step = stand_in_mps_step

    def step(self, dt):
        self.stand_in_mps_step(dt)
        self.cells.build()
        if self.bodies:
            self.bodies.project()
        self.dem.run(dt)


# ------------------------------------------------------------------------ analytic helpers

def test_analytic_contact_response():
    # one particle (m = 0.265 kg/m) on a wall: e = 0.76 needs zeta = 0.087, eta = 89.6 Ns/m
    zeta = -math.log(0.76) / math.sqrt(math.pi ** 2 + math.log(0.76) ** 2)
    assert abs(zeta - 0.0870) < 5e-4
    eta = dem.dashpot_for_restitution(0.76, dem.K_N, M)
    assert abs(eta - 89.6) < 0.1
    assert abs(eta - 2 * zeta * math.sqrt(M * dem.K_N)) < 1e-9
    e, tc = dem.restitution_and_contact_time(dem.K_N, eta, M, tension=True)
    assert abs(e - 0.76) < 1e-9 and abs(tc - math.pi / math.sqrt(dem.K_N / M * (1 - zeta ** 2))) < 1e-15
    # no tension: ends when the force does, a little earlier and bouncier; same limit at zeta -> 0
    e_nt, tc_nt = dem.restitution_and_contact_time(dem.K_N, eta, M)
    assert e < e_nt < e + 0.02 and 0.9 * tc < tc_nt < tc
    for eta in (1e-3, 1.0):
        a = dem.restitution_and_contact_time(dem.K_N, eta, M)
        b = dem.restitution_and_contact_time(dem.K_N, eta, M, tension=True)
        assert abs(a[0] - b[0]) < 2e-3 and abs(a[1] / b[1] - 1) < 2e-3
    # the printed dashpot: heavily over-damped, (almost) no rebound either way
    assert dem.restitution_and_contact_time(dem.K_N, 1e5, M, tension=True)[0] == 0.0
    assert dem.restitution_and_contact_time(dem.K_N, 1e5, M)[0] < 0.05
    # continuous through critical damping
    critical = 2 * math.sqrt(M * dem.K_N)
    for side in (1 - 1e-9, 1 + 1e-9):
        assert abs(dem.restitution_and_contact_time(dem.K_N, critical * side, M)[0] - math.exp(-2)) < 1e-6
    # the paper's step is ~50x finer than 30 points per single-particle contact needs
    assert dem.suggest_substeps(5e-5, dem.K_N, dem.ETA_N, M / 2) == 2
    assert dem.stable_substep(dem.K_N, 0.0, M) == pytest.approx(2 * math.sqrt(M / dem.K_N))


# ------------------------------------------------------------------------ head-on collisions

SPEEDS = (0.3, 2.0)
M_EFF = {"body-wall": 2 * M, "body-body": M, "grain-wall": M}


@pytest.fixture(scope="module")
def head_on(precision):
    """Per speed, three experiments far apart: a 2-particle body falling along its axis onto one
    wall particle (m_eff = 2m), two such bodies meeting along their axis (m_eff = m), and a
    sediment grain on a wall particle (m_eff = m); gaps are a few steps of travel. Plus a
    2-particle body touching a wall particle and leaving it at 0.5 m/s (no cohesion here).

    They sit near the origin: float32 resolves a position update dt v only to ulp(x) / (dt v),
    which at x = 0.5 m, 0.3 m/s and this test's fine step is 1 % of every step (that is the MPS
    update's resolution, not the contact law's)."""
    gap = 2e-5
    x, v, kind, body = [], [], [], []
    for n, speed in enumerate(SPEEDS):
        y = 0.05 + 0.1 * n
        x += [[0.05, y], [0.05, y + L0 + gap], [0.05, y + 2 * L0 + gap],  # wall, body
              [0.15, y], [0.15 - L0, y], [0.15 + L0 + gap, y], [0.15 + 2 * L0 + gap, y],  # 2 bodies
              [0.25, y], [0.25, y + L0 + gap]]  # wall, grain
        v += [[0, 0], [0, -speed], [0, -speed], [speed / 2, 0], [speed / 2, 0], [-speed / 2, 0],
              [-speed / 2, 0], [0, 0], [0, -speed]]
        kind += [WALL, BODY, BODY, BODY, BODY, BODY, BODY, WALL, SEDIMENT]
        body += [-1, 3 * n, 3 * n, 3 * n + 1, 3 * n + 1, 3 * n + 2, 3 * n + 2, -1, -1]
    x += [[0.35, 0.05], [0.35, 0.05 + L0 - 1e-6], [0.35, 0.05 + 2 * L0 - 1e-6]]
    v += [[0, 0], [0, 0.5], [0, 0.5]]
    kind += [WALL, BODY, BODY]
    body += [-1, 6, 6]
    lab = Lab(precision, x, np.array(v, float), kind, body, substeps=2, sediment=True)

    expected = {k: dem.restitution_and_contact_time(dem.K_N, dem.ETA_N, m) for k, m in M_EFF.items()}
    dt = min(tc for _, tc in expected.values()) / 200  # DEM step t_c/400: converged to < 0.5 %
    grains = lab.dem.n_members + np.arange(len(SPEEDS))  # DEM index: body members first
    touching = np.zeros((len(SPEEDS), 3), int)
    for _ in range(int(3 * max(tc for _, tc in expected.values()) / dt)):
        lab.step(dt)
        force = lab.bodies.force.to_numpy()[:6].reshape(len(SPEEDS), 3, 2)
        touching[:, 0] += np.any(force[:, 0] != 0, axis=1)
        touching[:, 1] += np.any(force[:, 1] != 0, axis=1)
        touching[:, 2] += np.any(lab.dem.force.to_numpy()[grains] != 0, axis=1)
    vel = lab.bodies.vel.to_numpy().astype(np.float64)
    grain_v = lab.particles.v.to_numpy().astype(np.float64)[8:18:9]
    measured = [{"body-wall": vel[3 * n, 1] / speed,
                 "body-body": (vel[3 * n + 2, 0] - vel[3 * n + 1, 0]) / speed,
                 "grain-wall": grain_v[n, 1] / speed} for n, speed in enumerate(SPEEDS)]
    return {"lab": lab, "dt": dt, "steps": _ + 1, "expected": expected, "measured": measured,
            "touching": touching}


def test_head_on_restitution_and_contact_time_match_the_contact_law(head_on):
    dt, expected = head_on["dt"], head_on["expected"]
    for n, speed in enumerate(SPEEDS):
        for c, (k, (e, tc)) in enumerate(expected.items()):
            measured = head_on["measured"][n][k]
            contact_time = head_on["touching"][n, c] * dt
            assert abs(measured / e - 1) < 0.01, (speed, k, measured, e)
            assert abs(contact_time / tc - 1) < 0.02, (speed, k, contact_time, tc)
    # a head-on hit along the axis turns nothing
    assert np.abs(head_on["lab"].bodies.omega.to_numpy()[:6]).max() < 1e-6 * max(SPEEDS) / L0


def test_no_tension_without_cohesion(head_on):
    lab = head_on["lab"]
    travel = 0.5 * head_on["steps"] * head_on["dt"]
    gap = lab.particles.x.to_numpy()[-2, 1] - 0.05
    assert gap > L0 + 0.99 * travel  # left the wall particle it touched ...
    assert lab.bodies.vel.to_numpy()[6, 1] >= 0.5  # ... pushed off, never held back


# ------------------------------------------------------------------------ Coulomb friction

MU_F = 0.5
TAN_ANGLES = {"holds": 0.8 * MU_F, "slides": 1.25 * MU_F}


@pytest.fixture(scope="module")
def incline(precision):
    """Two 2 x 6 slabs, each on a straight row of wall particles rising at atan(tan_angle). The
    wall particles are dense (the row's bumps are (s/2)^2 / (2 l0) = 8 um deep, a few elastic
    overlaps) and their spacing is not a fraction of l0, so a slab's six bottom discs sit at
    different phases of the bumps and geometric interlock stays small: what holds a slab is
    friction. The sliding slab runs off its row after ~0.4 s and falls freely; nothing minds."""
    spacing = L0 / 12.7
    x, kind, body, frames = [], [], [], {}
    for b, (name, tan_angle) in enumerate(TAN_ANGLES.items()):
        alpha = math.atan(tan_angle)
        along = np.array([math.cos(alpha), math.sin(alpha)])
        normal = np.array([-math.sin(alpha), math.cos(alpha)])
        foot = np.array([1.5 + 0.3 * b, 0.5])
        walls = foot + np.arange(int(-0.1 / spacing), int(0.05 / spacing))[:, None] * spacing * along
        slab = shape_from_mask(["######", "######"], L0, (0.0, 0.0))
        slab -= slab.mean(0)
        slab = slab[:, :1] * along + (slab[:, 1:] + 0.5 * L0 + L0 + 1e-5) * normal + foot
        x += [walls, slab]
        kind += [WALL] * len(walls) + [BODY] * len(slab)
        body += [-1] * len(walls) + [b] * len(slab)
        frames[name] = (b, along, alpha)
    x = np.concatenate(x)
    lab = Lab(precision, x, np.zeros_like(x), kind, body, gravity=(0.0, -G), mu_f=MU_F, substeps=10,
              max_neighbours=128, max_contacts=32, candidate_margin=0.2)
    dt = 5e-4
    record = {}

    def along_slope():
        com = lab.bodies.com.to_numpy().astype(np.float64)
        vel = lab.bodies.vel.to_numpy().astype(np.float64)
        return {name: (com[b] @ along, vel[b] @ along) for name, (b, along, _) in frames.items()}

    for n in range(3001):
        if n in (100, 500, 1000, 3000):
            record[n] = along_slope()
            record[n, "angle"] = lab.bodies.angle.to_numpy().astype(np.float64)
        lab.step(dt)
    return {"record": record, "frames": frames, "dt": dt}


def test_body_on_an_incline_holds_below_the_friction_angle(incline):
    record = incline["record"]
    b = incline["frames"]["holds"][0]
    # settled by 0.5 s (landing, rocking); then one second at rest to 1e-4 l0 (float32 resolves
    # ~1e-7 m here). Counting the MPS step's velocity change into the springs, or losing their
    # history between MPS steps, makes it creep by millimetres. (The end-of-step velocity is not
    # zero but about -g dt/2: gravity comes as one kick per MPS step and the contacts take it out
    # over the step; the displacement is what tells rest.)
    moved = record[3000]["holds"][0] - record[1000]["holds"][0]
    assert abs(moved) < 1e-6
    assert abs(record[3000, "angle"][b] - record[1000, "angle"][b]) < 1e-4


def test_body_on_an_incline_slides_above_the_friction_angle(incline):
    record, dt = incline["record"], incline["dt"]
    alpha = incline["frames"]["slides"][2]
    acceleration = -(record[500]["slides"][1] - record[100]["slides"][1]) / (400 * dt)
    coulomb = G * (math.sin(alpha) - MU_F * math.cos(alpha))
    assert abs(acceleration / coulomb - 1) < 0.1, (acceleration, coulomb)


# ------------------------------------------------------------------------ collisions of clasts

def clast_lab(precision, single_kernel):
    """Two groups far apart, no gravity. Free: a cobble and a gravel clast flying at each other
    off-centre, spinning, and a third body joining in. Boxed: the same three inside a ring of
    wall particles, bouncing about."""
    x, v, kind, body = [], [], [], []
    for group, shift in enumerate((0.0, 1.0)):
        shapes = [compact_cluster(12, L0, (1.0 + shift, 0.5)),
                  compact_cluster(4, L0, (1.06 + shift, 0.515)),
                  shape_from_mask(["##.", ".##"], L0, (0.98 + shift, 0.535))]
        velocities = [(0.8, 0.0, 5.0), (-1.2, 0.1, -9.0), (0.3, -0.6, 2.0)]
        for b, (pts, (vx, vy, w)) in enumerate(zip(shapes, velocities)):
            q = pts - pts.mean(0)
            x.append(pts)
            v.append(np.array([vx, vy]) + w * np.stack([-q[:, 1], q[:, 0]], 1))
            kind += [BODY] * len(pts)
            body += [3 * group + b] * len(pts)
    ring = [(1.92 + i * L0, y) for i in range(21) for y in (0.45, 0.60)]
    ring += [(xw, 0.46 + j * L0) for j in range(14) for xw in (1.92, 2.12)]
    x.append(np.array(ring))
    v.append(np.zeros((len(ring), 2)))
    kind += [WALL] * len(ring)
    body += [-1] * len(ring)
    return Lab(precision, np.concatenate(x), np.concatenate(v), np.array(kind), np.array(body),
               substeps=4, single_kernel=single_kernel)


def free_group_totals(lab):
    p = lab.bodies.body_momenta()
    com = lab.bodies.com.to_numpy().astype(np.float64)[:3]
    momentum = p["momentum"][:3]
    spin = (p["angular_momentum"][:3] + com[:, 0] * momentum[:, 1] - com[:, 1] * momentum[:, 0]).sum()
    return momentum.sum(0), spin, p["kinetic_energy"][:3].sum(), np.abs(momentum).sum()


@pytest.fixture(scope="module")
def clasts(precision):
    labs = [clast_lab(precision, single_kernel=flag) for flag in (True, False)]
    before = free_group_totals(labs[0])
    touching = np.zeros(6, int)
    for _ in range(300):
        for lab in labs:
            lab.step(1e-4)
        touching += np.any(labs[0].bodies.force.to_numpy() != 0, axis=1)
    return {"labs": labs, "before": before, "after": free_group_totals(labs[0]), "touching": touching}


def test_collisions_conserve_momentum_and_dissipate_energy(clasts, precision):
    (p0, l0, e0, scale), (p1, l1, e1, _) = clasts["before"], clasts["after"]
    assert np.all(clasts["touching"] > 10)  # every body did collide
    tol = 1e-9 if precision == "float64" else 2e-5
    assert np.abs(p1 - p0).max() < tol * scale
    assert abs(l1 - l0) < tol * scale * 2.0  # lever arms about the origin ~1 m
    assert e1 < e0


def test_one_kernel_and_per_substep_kernels_agree_bit_for_bit(clasts):
    assert clasts["labs"][0].dem.single_kernel and not clasts["labs"][1].dem.single_kernel
    a, b = (lab.particles.snapshot() for lab in clasts["labs"])
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["v"], b["v"])
    np.testing.assert_array_equal(*(lab.bodies.omega.to_numpy() for lab in clasts["labs"]))


# ------------------------------------------------------------------------ cohesion

def test_cohesive_bond_holds_until_stretched_past_a_tenth_of_the_diameter(precision):
    """2-particle bodies touching wall particles leave them at 0.5 and 3 m/s. Breaking a bond
    takes k_n (0.1 l0)^2 / 2 = 0.5 J; 0.5 m/s brings 0.07 J, 3 m/s 2.4 J. (Without cohesion the
    slow one leaves: test_no_tension_without_cohesion.)"""
    speeds = (0.5, 3.0)
    x, v = [], []
    for n, speed in enumerate(speeds):
        x += [[1.0 + 0.1 * n, 0.5], [1.0 + 0.1 * n, 0.5 + L0 - 1e-6], [1.0 + 0.1 * n, 0.5 + 2 * L0 - 1e-6]]
        v += [[0.0, 0.0], [0.0, speed], [0.0, speed]]
    lab = Lab(precision, x, np.array(v), [WALL, BODY, BODY] * 2, [-1, 0, 0, -1, 1, 1], cohesion=True,
              substeps=4)
    farthest = np.zeros(2)
    for _ in range(300):
        lab.step(1e-4)
        farthest = np.maximum(farthest, lab.particles.x.to_numpy()[[1, 4], 1] - 0.5)
    gap = lab.particles.x.to_numpy()[[1, 4], 1] - 0.5
    vel = lab.bodies.vel.to_numpy()[:, 1]
    assert L0 < farthest[0] < (1 + dem.COHESION_BREAK) * L0  # the slow one is held ...
    assert gap[0] < (1 + dem.COHESION_BREAK) * L0
    assert gap[1] > 1.5 * L0 and 0 < vel[1] < speeds[1]  # ... the fast one breaks free, slowed


# ------------------------------------------------------------------------ set-up checks

@pytest.mark.parametrize("name, value", [
    ("k_n", -1.0), ("k_n", 0.0), ("k_n", math.nan), ("k_s", -1.0), ("eta_n", -1.0), ("eta_s", -5.0),
    ("mu_f", -0.1), ("mu_f", math.inf), ("substeps", 0), ("substeps", 2.5), ("l0", 0.0),
    ("max_contacts", 0), ("candidate_margin", -0.5)])
def test_invalid_parameters_raise_naming_the_parameter(head_on, name, value):
    lab = head_on["lab"]
    args = {"l0": L0, name: value}
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        dem.DEMContacts(lab.particles, lab.bodies, lab.cells, **args)


def test_set_up_errors_and_particle_selection(head_on):
    lab = head_on["lab"]
    kind = lab.particles.kind.to_numpy()
    assert lab.dem.n_active == np.sum(kind == BODY) + np.sum(kind == SEDIMENT)
    plain = dem.DEMContacts(lab.particles, lab.bodies, lab.cells, L0)
    assert plain.n_active == np.sum(kind == BODY)  # grains only with sediment=True
    narrow = CellList(lab.particles, (0.0, 0.0), (2.0, 1.0), 1.2 * L0)
    with pytest.raises(ValueError, match="neighbours.radius"):
        dem.DEMContacts(lab.particles, lab.bodies, narrow, L0)
    with pytest.raises(ValueError, match="bodies is None"):
        dem.DEMContacts(lab.particles, None, lab.cells, L0)
    coarse = dem.DEMContacts(lab.particles, lab.bodies, lab.cells, L0, substeps=1)
    with pytest.raises(ValueError, match="substeps=1 .* use substeps >= "):
        coarse.run(2e-3)
