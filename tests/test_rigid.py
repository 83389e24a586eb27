"""Rigid bodies: lattice shapes, set-up, the passively moving solid projection, free motion."""

import numpy as np
import pytest
import taichi as ti

from taichi_dem_mps import runtime
from taichi_dem_mps.particles import BODY, WATER, Particles
from taichi_dem_mps.rigid import MEMBER_SELF_INERTIA, RigidBodies, compact_cluster, shape_from_mask

# The precision fixture starts Taichi for the module and its fields live across tests
# (tests/conftest.py).
KEEPS_TAICHI_FIELDS = True

L0 = 0.01
RHO = 2650.0
M = RHO * L0 ** 2
EPS = {"float64": np.finfo(np.float64).eps, "float32": np.finfo(np.float32).eps}


@pytest.fixture(scope="module", params=["float64", "float32"])
def precision(request):
    runtime.init(precision=request.param)
    yield request.param
    runtime.reset()


def three_bodies_and_water():
    """A cobble, a gravel clast and an L-shaped body, with water particles (not members) around,
    at coordinates of the size of a real tank (float32 keeps ~1e-7 m there)."""
    shapes = [compact_cluster(12, L0, (1.20, 0.30)),
              compact_cluster(4, L0, (1.30, 0.31)),
              shape_from_mask(["#..", "#..", "###"], L0, (1.40, 0.28))]
    x = np.concatenate(shapes + [np.array([[1.25, 0.40], [1.35, 0.45]])])
    body = np.concatenate([np.full(len(s), b) for b, s in enumerate(shapes)] + [[-1, -1]])
    kind = np.where(body >= 0, BODY, WATER)
    return x, kind, body


def make_bodies(precision, x, v, kind, body):
    real = runtime.init(precision=precision)
    n = len(x)
    particles = Particles(n, real)
    particles.load(x, v, kind, np.full(n, RHO), np.full(n, 1e-3), body)
    bodies = RigidBodies(particles, int(body.max()) + 1, L0, real)
    bodies.init_from_particles()
    return particles, bodies


def member_distances(particles, bodies):
    x = particles.snapshot()["x"]
    members = bodies.members.to_numpy()[:bodies.n_members]
    ids = particles.body.to_numpy()[members]
    out = []
    for b in range(bodies.n_bodies):
        p = x[members[ids == b]]
        out.append(np.linalg.norm(p[:, None] - p[None], axis=-1))
    return out


# ------------------------------------------------------------------------ shapes

def test_compact_cluster_gives_the_roundest_lattice_clasts():
    four = compact_cluster(4, L0, (0.0, 0.0)) / L0
    assert sorted(map(tuple, np.round(four - four.min(0)).astype(int))) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    twelve = compact_cluster(12, L0, (0.0, 0.0)) / L0
    cells = set(map(tuple, np.round(twelve - twelve.min(0)).astype(int)))
    full = {(i, j) for i in range(4) for j in range(4)}
    assert cells == full - {(0, 0), (0, 3), (3, 0), (3, 3)}  # 4 x 4 without corners
    for n in range(1, 30):
        centre = np.array([0.7312, 0.2041])
        pts = compact_cluster(n, L0, centre, lattice_origin=(0.003, 0.0))
        assert len(pts) == n
        assert len({tuple(p) for p in np.round((pts - (0.003, 0.0)) / L0).astype(int)}) == n
        np.testing.assert_allclose((pts - (0.003, 0.0)) / L0, np.round((pts - (0.003, 0.0)) / L0),
                                   atol=1e-9)  # on the lattice
        assert np.linalg.norm(pts.mean(0) - centre) < L0
        np.testing.assert_array_equal(pts, compact_cluster(n, L0, centre, lattice_origin=(0.003, 0.0)))


def test_shape_from_mask_draws_as_seen_and_rejects_bad_masks():
    pts = shape_from_mask(["#.", "##"], L0, (1.0, 2.0))
    assert sorted(map(tuple, np.round((pts - (1.0, 2.0)) / L0).astype(int))) == [(0, 0), (0, 1), (1, 0)]
    np.testing.assert_array_equal(shape_from_mask(np.array([[1, 0], [1, 1]]), L0, (1.0, 2.0)), pts)
    with pytest.raises(ValueError, match="connected"):
        shape_from_mask(["#..", "..#"], L0, (0, 0))
    with pytest.raises(ValueError, match="at least 2"):
        shape_from_mask(["#"], L0, (0, 0))


# ------------------------------------------------------------------------ set-up

def test_init_from_particles_mass_inertia_and_rigid_fit(precision):
    x, kind, body = three_bodies_and_water()
    centre = np.array([[x[body == b].mean(0)] for b in range(3)])[:, 0]
    vel = np.array([[0.3, -0.2], [-1.0, 0.5], [0.0, 2.0]])
    omega = np.array([4.0, -7.0, 1.5])
    q = x - centre[np.maximum(body, 0)]
    v = vel[np.maximum(body, 0)] + omega[np.maximum(body, 0), None] * np.stack([-q[:, 1], q[:, 0]], 1)
    v[body < 0] = 0.0
    particles, bodies = make_bodies(precision, x, v, kind, body)
    rtol = 1e-12 if precision == "float64" else 1e-5
    np.testing.assert_allclose(bodies.mass.to_numpy(), [12 * M, 4 * M, 5 * M], rtol=rtol)
    # 12-cluster: points 22 m l0^2 (4 at |q|^2 = 1/2, 8 at 5/2) plus 12 cells; 2 x 2: 2 + 4 cells
    cells = MEMBER_SELF_INERTIA * M * L0 ** 2
    np.testing.assert_allclose(bodies.inertia.to_numpy()[:2], [22 * M * L0 ** 2 + 12 * cells,
                                                              2 * M * L0 ** 2 + 4 * cells], rtol=rtol)
    np.testing.assert_allclose(bodies.com.to_numpy(), centre, rtol=rtol)
    np.testing.assert_allclose(bodies.vel.to_numpy(), vel, rtol=10 * rtol, atol=10 * rtol)
    np.testing.assert_allclose(bodies.omega.to_numpy(), omega, rtol=10 * rtol)
    assert list(bodies.count.to_numpy()) == [12, 4, 5]


def test_invalid_bodies_are_rejected(precision):
    x, kind, body = three_bodies_and_water()
    lonely = body.copy()
    lonely[np.flatnonzero(body == 1)[1:]] = 0  # body 1 keeps one member
    for bad_body, bad_kind, match in [(lonely, kind, "at least 2"),
                                      (body, np.where(body >= 0, WATER, WATER), "BODY"),
                                      (np.where(body == 2, 7, body), kind, "out of range")]:
        real = runtime.init(precision=precision)
        particles = Particles(len(x), real)
        particles.load(x, np.zeros_like(x), bad_kind, np.full(len(x), RHO), np.zeros(len(x)), bad_body)
        with pytest.raises(ValueError, match=match):
            RigidBodies(particles, 3, L0, real).init_from_particles()


# ------------------------------------------------------------------------ projection

def relative(change, scale):
    return np.abs(change) / scale


def test_projection_conserves_momentum_and_never_adds_energy(precision):
    rng = np.random.default_rng(1)
    x, kind, body = three_bodies_and_water()
    particles, bodies = make_bodies(precision, x, rng.normal(size=x.shape), kind, body)
    tol = 1e-9 if precision == "float64" else 1e-5
    np_real = np.float64 if precision == "float64" else np.float32
    for trial in range(5):
        v = rng.normal(scale=0.5, size=x.shape) + rng.normal(size=2)
        particles.v.from_numpy(v.astype(np_real))
        before = bodies.member_momenta()
        snap = particles.snapshot()
        vs = snap["v"]
        members = body >= 0
        speed = np.linalg.norm(vs[members], axis=1)
        arm = np.linalg.norm(snap["x"][members] - bodies.com.to_numpy()[body[members]], axis=1)
        p_scale = np.bincount(body[members], weights=M * speed)
        l_scale = (np.bincount(body[members], weights=M * speed * arm)
                   + np.abs(bodies.inertia_cells.to_numpy() * bodies.omega.to_numpy()))
        bodies.project()
        after = bodies.member_momenta()
        body_state = bodies.body_momenta()
        assert relative(after["momentum"] - before["momentum"], p_scale[:, None]).max() < tol
        assert relative(after["angular_momentum"] - before["angular_momentum"], l_scale).max() < tol
        l_origin_scale = l_scale + p_scale * 1.5  # |r| <= 1.5 m here
        assert relative(after["angular_momentum_origin"] - before["angular_momentum_origin"],
                        l_origin_scale).max() < tol
        assert np.all(after["kinetic_energy"] <= before["kinetic_energy"] * (1 + tol))
        # the members now move exactly as the body state says
        np.testing.assert_allclose(body_state["momentum"], after["momentum"], rtol=tol, atol=tol * p_scale.max())
        np.testing.assert_allclose(body_state["angular_momentum"], after["angular_momentum"],
                                   rtol=tol, atol=tol * l_scale.max())
        np.testing.assert_allclose(body_state["kinetic_energy"], after["kinetic_energy"], rtol=tol)
    water = ~members
    np.testing.assert_array_equal(particles.snapshot()["v"][water], vs[water])


def test_a_push_through_the_centre_does_not_turn_a_spinning_body(precision):
    """The MPS step's order: the members fly straight on (x += dt u), the pressure correction finds
    a velocity change dv there and moves them on by dt dv. A dv pointing at the centre, where it
    was found, has no torque: the spin must stay. About the final positions it would have one,
    dt sum m u x dv, along the spin for a push inwards, which spun cobbles up (rigid.py)."""
    rng = np.random.default_rng(4)
    x, kind, body = three_bodies_and_water()
    members = body >= 0
    centre = np.array([x[body == b].mean(0) for b in range(3)])
    omega0 = np.array([-120.0, 80.0, 200.0])
    q = x - centre[np.maximum(body, 0)]
    v = omega0[np.maximum(body, 0), None] * np.stack([-q[:, 1], q[:, 0]], 1) + [0.3, -0.2]
    v[~members] = 0.0
    particles, bodies = make_bodies(precision, x, v, kind, body)
    np_real = np.float64 if precision == "float64" else np.float32
    dt = 1.5e-3
    flown = x + dt * v
    centre_now = np.array([flown[body == b].mean(0) for b in range(3)])
    towards = centre_now[np.maximum(body, 0)] - flown
    dv = np.where(members[:, None], rng.uniform(0.5, 2.0, (len(x), 1)) * towards, 0.0)
    particles.x.from_numpy((flown + dt * dv).astype(np_real))
    particles.v.from_numpy((v + dv).astype(np_real))
    particles.pressure_dv.from_numpy(dv.astype(np_real))
    lagging = dt * np.bincount(body[members], weights=M * (v[:, 0] * dv[:, 1] - v[:, 1] * dv[:, 0])[members])
    assert np.all(np.abs(lagging / bodies.inertia.to_numpy()) > 0.05)  # rad/s: what is at stake
    bodies.project(dt)
    tol = 1e-9 if precision == "float64" else 1e-5
    np.testing.assert_allclose(bodies.omega.to_numpy(), omega0, rtol=tol)


def test_projection_of_a_distorted_body_restores_its_shape(precision):
    """Members arriving out of formation: angular momentum is still conserved; kinetic energy can
    rise at most by the inertia ratio sum m|q|^2 / sum m|q0|^2 on its rotational part."""
    rng = np.random.default_rng(2)
    x, kind, body = three_bodies_and_water()
    particles, bodies = make_bodies(precision, x, np.zeros_like(x), kind, body)
    reference = member_distances(particles, bodies)
    np_real = np.float64 if precision == "float64" else np.float32
    tol = 1e-9 if precision == "float64" else 1e-5
    cells = bodies.inertia_cells.to_numpy().astype(np.float64)
    points = bodies.inertia.to_numpy().astype(np.float64) - cells
    for trial in range(5):
        snap = particles.snapshot()
        jitter = np.where((body >= 0)[:, None], rng.normal(scale=0.02 * L0, size=x.shape), 0.0)
        particles.x.from_numpy((snap["x"] + jitter).astype(np_real))
        particles.v.from_numpy(rng.normal(size=x.shape).astype(np_real))
        before = bodies.member_momenta()
        bodies.project()
        after = bodies.member_momenta()
        ratio = np.maximum(1.0, before["inertia_now"] / points)
        translational = 0.5 * np.linalg.norm(before["momentum"], axis=1) ** 2 / bodies.mass.to_numpy()
        bound = translational + ratio * (before["kinetic_energy"] - translational)
        assert np.all(after["kinetic_energy"] <= bound * (1 + tol))
        scale = np.abs(before["angular_momentum"]).max() + 1e-3
        assert relative(after["angular_momentum"] - before["angular_momentum"], scale).max() < tol
        for d, d0 in zip(member_distances(particles, bodies), reference):
            np.testing.assert_allclose(d, d0, atol=20 * EPS[precision] * 1.5)


def test_tumbling_bodies_keep_their_shape_for_10000_steps(precision):
    """Free flight x += dt v, then projection, 10,000 times. Body 0 tumbles freely: its spin must
    stay put and its angle advance by atan(omega dt) a step (the least-squares fit of a rotation
    to members that moved along their tangents). The others get random kicks every step."""
    real = runtime.init(precision=precision)
    rng = np.random.default_rng(3)
    x, kind, body = three_bodies_and_water()
    centre = np.array([x[body == b].mean(0) for b in range(3)])
    omega0 = rng.uniform(-20, 20, 3)
    q = x - centre[np.maximum(body, 0)]
    v = omega0[np.maximum(body, 0), None] * np.stack([-q[:, 1], q[:, 0]], 1)
    v[body < 0] = 0.0
    particles, bodies = make_bodies(precision, x, v, kind, body)
    reference = member_distances(particles, bodies)
    dt = 5e-5

    @ti.kernel
    def free_flight_with_kicks(dt: float, amplitude: float):
        for i in particles.x:
            if particles.kind[i] == BODY:
                if particles.body[i] > 0:
                    particles.v[i] += amplitude * ti.Vector([ti.random(real) - 0.5, ti.random(real) - 0.5])
                particles.x[i] += dt * particles.v[i]

    steps = 10_000
    for _ in range(steps):
        free_flight_with_kicks(dt, 0.02)
        bodies.project()
    snap = particles.snapshot()
    reach = np.abs(snap["x"][body >= 0]).max() + 0.03
    # float64: 1e-9 relative as asked; float32: each coordinate is r_g + R q0 rounded, a few ulp of
    # the position (~1 m here), i.e. ~1e-6 m of a 1e-2 m spacing: 1e-4 of l0, nothing for MPS
    bound = 1e-9 * L0 if precision == "float64" else 8 * EPS[precision] * reach
    for d, d0 in zip(member_distances(particles, bodies), reference):
        assert np.abs(d - d0).max() < bound
    omega = bodies.omega.to_numpy().astype(np.float64)
    if precision == "float64":
        spin_tol = angle_tol = 1e-9
    else:
        # every free-flight step rounds each member position to ~eps |x|; seen from the centre that
        # is a relative error eps |x| / |q| in spin and angle, a random walk over the steps (3 sigma)
        arm = np.sqrt((bodies.q0.to_numpy()[body == 0] ** 2).sum(1).mean())
        spin_tol = angle_tol = 3 * np.sqrt(steps) * EPS[precision] * reach / arm
    assert abs(omega[0] / omega0[0] - 1) < spin_tol
    expected = steps * np.arctan(omega0[0] * dt)
    angle_error = (bodies.angle.to_numpy()[0] - expected + np.pi) % (2 * np.pi) - np.pi
    assert abs(angle_error) < angle_tol
    # the kicked bodies did tumble about (the test is not vacuous)
    assert np.all(np.abs(omega[1:] - omega0[1:]) > 1e-3)


def test_integrate_is_symplectic_euler_under_constant_loads(precision):
    x, kind, body = three_bodies_and_water()
    particles, bodies = make_bodies(precision, x, np.zeros_like(x), kind, body)
    reference = member_distances(particles, bodies)
    np_real = np.float64 if precision == "float64" else np.float32
    mass = bodies.mass.to_numpy().astype(np.float64)
    inertia = bodies.inertia.to_numpy().astype(np.float64)
    com0 = bodies.com.to_numpy().astype(np.float64)
    force = np.array([[0.0, -9.81], [1.0, 0.0], [0.0, 0.5]]) * mass[:, None]
    torque = np.array([0.3, -0.1, 0.02]) * inertia
    bodies.force.from_numpy(force.astype(np_real))
    bodies.torque.from_numpy(torque.astype(np_real))
    dt, n = 1e-3, 200
    for _ in range(n):
        bodies.integrate(dt)
    rtol = 1e-9 if precision == "float64" else 1e-4
    a = force / mass[:, None]
    np.testing.assert_allclose(bodies.vel.to_numpy(), n * dt * a, rtol=rtol)
    np.testing.assert_allclose(bodies.com.to_numpy(), com0 + a * dt * dt * n * (n + 1) / 2, rtol=rtol)
    alpha = torque / inertia
    expected_angle = alpha * dt * dt * n * (n + 1) / 2
    np.testing.assert_allclose(bodies.angle.to_numpy(), expected_angle, rtol=rtol)
    for d, d0 in zip(member_distances(particles, bodies), reference):
        np.testing.assert_allclose(d, d0, atol=20 * EPS[precision] * 1.5)
