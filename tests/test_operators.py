"""MPS operators on a lattice, through the stages that use them: the pressure gradient of the
correction step, the Laplacian of the viscosity step and of the pressure Poisson matrix."""

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene, scene_from_dict
from taichi_dem_mps.particles import BODY, SEDIMENT, WATER
from taichi_dem_mps.solver import Simulation

from conftest import scene_dict


def build(precision, **solver):
    # dt = 1 s reads the operators off the velocities: shifts of metres, which the correction
    # limiter (solver.max_correction_shift) is there to cut, so it is off here
    data = scene_dict(precision=precision, max_correction_shift=0.0, **solver)
    data["gravity"] = [0.0, 0.0]
    sim = Simulation(scene_from_dict(data))
    sim.dt[None] = 1.0
    return sim


def interior(sim, margin=5):
    """Water particles at least ``margin`` spacings from walls and the free surface."""
    x = sim.layout.x
    l0 = sim.scene.solver.l0
    return np.flatnonzero((sim.layout.kind == WATER) & (x[:, 0] > margin * l0)
                          & (x[:, 0] < 0.4 - margin * l0) & (x[:, 1] > margin * l0)
                          & (x[:, 1] < 0.3 - margin * l0))


@pytest.mark.parametrize("form", ["minimum", "constraint"])
def test_gradient_of_linear_field(precision, form):
    sim = build(precision, pressure_gradient=form)
    x = sim.layout.x
    a = np.array([300.0, -1200.0])  # Pa/m
    p = 2000.0 + x @ a
    sim.particles.p.from_numpy(p.astype(sim.particles.p.to_numpy().dtype))
    sim.particles.v.fill(0)
    sim.particles.rho.fill(1.0)
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)  # the pairs' geometry
    sim.mps.correct_by_pressure_gradient(sim.dt)  # with dt = 1, rho = 1: v = -grad p
    grad = -sim.particles.v.to_numpy()[interior(sim)]
    err = np.abs(grad - a).max() / np.abs(a).max()
    assert err < 0.05, f"gradient off by {100 * err:.2f} %"


@pytest.mark.parametrize("path", ["pair viscosity", "uniform viscosity"])
def test_viscous_laplacian_of_quadratic_field(precision, path):
    """Both forms of the explicit stage's sum: each pair's viscosity (a fresh build), and mu_i
    taken out of it (once the number density has found every neighbour of one material)."""
    sim = build(precision)
    if path == "uniform viscosity":
        sim.mps.compute_number_density(sim.scene.solver.surface_beta)
        assert sim.mps.uniform_viscosity.to_numpy()[interior(sim)].all()
    x = sim.layout.x
    nu = 1e-6
    v = np.column_stack([x[:, 0] ** 2 + x[:, 1] ** 2, 3 * x[:, 0] * x[:, 1] - x[:, 1] ** 2])
    lap_exact = np.array([4.0, -2.0])  # lap(x^2 + y^2), lap(3xy - y^2)
    dtype = sim.particles.v.to_numpy().dtype
    sim.particles.v.from_numpy(v.astype(dtype))
    sim.mps.predict(sim.dt)  # g = 0, dt = 1: v' - v = nu lap v (no pair is close enough to collide)
    lap = (sim.particles.v.to_numpy().astype(np.float64) - v)[interior(sim)] / nu
    err = np.abs(lap - lap_exact).max() / np.abs(lap_exact).max()
    assert err < 0.05, f"viscous Laplacian off by {100 * err:.2f} %"


def test_pressure_matrix_laplacian_of_quadratic_field(precision):
    sim = build(precision, compressibility=0.0)
    x = sim.layout.x
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    ps = sim.pressure
    ps.assemble_rows(sim.dt)  # the matrix by particle, as the per-phase driver reads it
    phi = x[:, 0] ** 2 + 2 * x[:, 1] ** 2  # lap = 6
    ps.d.from_numpy(phi.astype(ps.d.to_numpy().dtype))
    ps.apply_matrix()
    # rows are sum_j c_ij (phi_i - phi_j) = -lap(phi) / rho
    lap = -ps.Ad.to_numpy().astype(np.float64)[interior(sim)] * 1000.0
    err = np.abs(lap - 6.0).max() / 6.0
    assert err < 0.05, f"PPE Laplacian off by {100 * err:.2f} %"


def test_mixed_source_is_minus_the_divergence_of_a_linear_field(precision):
    """The mixed source (Tanaka & Masunaga 2010) at dt = 1, where the lattice holds n = n0, is
    -<div u>: for u = A x on a lattice the MPS divergence is trace(A) exactly, the lattice's
    sum of r r^T w / r^2 being (n0 / d) I."""
    sim = build(precision, pressure_source="mixed", relaxation=0.01)
    x = sim.layout.x
    A = np.array([[0.8, -1.2], [0.7, 0.4]])  # 1/s; div u = 1.2
    dtype = sim.particles.v.to_numpy().dtype
    sim.particles.v.from_numpy((x @ A.T).astype(dtype))
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    sim.pressure.assemble_rows(sim.dt)  # the source by particle
    div = -sim.pressure.b.to_numpy().astype(np.float64)[interior(sim)]
    err = np.abs(div - np.trace(A)).max() / np.trace(A)
    assert err < 1e-4, f"divergence off by {100 * err:.4f} %"


def test_lattice_number_density_is_n0(precision):
    sim = build(precision)
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    n = sim.particles.n.to_numpy()[interior(sim, margin=3)]
    assert np.allclose(n, sim.constants.n0, rtol=1e-5)
    surface = sim.particles.surface.to_numpy()
    assert not surface[interior(sim, margin=3)].any()
    top = np.flatnonzero((sim.layout.kind == WATER) & (sim.layout.x[:, 1] > 0.29))
    assert surface[top].all(), "the top row of the water is the free surface"


def test_uniform_viscosity_flag_matches_brute_force():
    """In the stratified tank (sediment fluid under water) a particle is marked uniform exactly
    when no moving particle of another viscosity lies within its list radius."""
    sim = Simulation(load_scene("stratified"))
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    snap = sim.particles.snapshot()
    x, kind, mu = snap["x"], snap["kind"], snap["mu"]
    moving = np.isin(kind, (WATER, SEDIMENT, BODY))
    flag = sim.mps.uniform_viscosity.to_numpy()
    radius = sim.cells.radius
    idx = np.flatnonzero(moving)
    d = np.linalg.norm(x[idx, None, :] - x[None, idx, :], axis=-1)
    other = (d < radius) & (d > 0) & (mu[idx][None, :] != mu[idx][:, None])
    expected = ~other.any(axis=1)
    assert (flag[idx] == expected).all()
    assert expected.any() and (~expected).any(), "the tank has both kinds of particle"


# ----------------------------------------------------------------- the Khayyer-Gotoh corrections

def jittered(sim, amplitude, seed=0):
    """Moves every water particle by up to ``amplitude`` l0 in each direction (uniform, fixed
    seed) and rebuilds the neighbour lists: a lattice no longer regular."""
    rng = np.random.default_rng(seed)
    x = sim.layout.x.copy()
    water = sim.layout.kind == WATER
    x[water] += rng.uniform(-amplitude, amplitude, (water.sum(), 2)) * sim.scene.solver.l0
    sim.particles.x.from_numpy(x.astype(sim.particles.x.to_numpy().dtype))
    sim.cells.build()
    return x


def pressure_correction_impulses(sim, p):
    """The correction stage's velocity change of every particle for pressures p (dt = 1)."""
    sim.particles.p.from_numpy(p.astype(sim.particles.p.to_numpy().dtype))
    sim.particles.v.fill(0)
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    if sim.scene.solver.pressure_gradient == "cmps":
        sim.mps.find_minimum_pressure()
    sim.mps.correct_by_pressure_gradient(sim.dt)
    return sim.particles.pressure_dv.to_numpy().astype(np.float64)


@pytest.mark.parametrize("form", ["cmps", "minimum"])
def test_cmps_conserves_momentum_of_a_free_cloud(precision, form):
    """A cloud of water 0.1 m from every wall (no fixed particle within reach), jittered, with
    random pressures: the cmps pair forces are equal and opposite along the line of centres,
    so the cloud's linear and angular momentum stay as they were to round-off; Koshizuka's
    minimum form, the control, breaks both."""
    data = scene_dict(precision=precision, pressure_gradient=form, max_correction_shift=0.0)  # see build
    data["gravity"] = [0.0, 0.0]
    data["fluids"] = [{"material": "water", "box": [[0.1, 0.1], [0.3, 0.25]]}]
    sim = Simulation(scene_from_dict(data))
    sim.dt[None] = 1.0
    x = jittered(sim, 0.2)
    water = sim.layout.kind == WATER
    p = np.where(water, np.random.default_rng(1).uniform(0.0, 2000.0, len(x)), 0.0)
    dv = pressure_correction_impulses(sim, p)[water]
    m = 1000.0 * sim.scene.solver.l0 ** 2  # kg/m: every particle has the same volume l0^2
    r = x[water] - x[water].mean(axis=0)
    linear = np.abs((m * dv).sum(axis=0)).max()
    angular = abs((m * (r[:, 0] * dv[:, 1] - r[:, 1] * dv[:, 0])).sum())
    # the scale of what cancels: one particle's impulse, and its moment about the centre
    scale = m * np.abs(dv).max()
    eps = 1e-5 if precision == "float32" else 1e-12
    if form == "cmps":
        assert linear < eps * scale * len(dv), f"linear momentum {linear:.3g} against {scale:.3g}"
        assert angular < eps * scale * len(dv) * 0.1, f"angular momentum {angular:.3g}"
    else:
        assert linear > 1e-3 * scale and angular > 1e-4 * scale


@pytest.mark.parametrize("correction", [True, False])
def test_corrected_gradient_of_linear_field_on_a_jittered_lattice(precision, correction):
    """With the corrective matrix the minimum form's gradient of a linear field is exact to
    round-off on a lattice jittered by 0.2 l0; without it, the control, it is off by percents."""
    sim = build(precision, gradient_correction=correction)
    x = jittered(sim, 0.2)
    a = np.array([300.0, -1200.0])  # Pa/m
    p = 2000.0 + x @ a
    sim.particles.rho.fill(1.0)
    grad = -pressure_correction_impulses(sim, p)[interior(sim)]
    err = np.abs(grad - a).max() / np.abs(a).max()
    if correction:
        assert err < (1e-3 if precision == "float32" else 1e-9), f"gradient off by {err:.3g}"
    else:
        assert err > 0.01, f"the uncorrected gradient is off by only {100 * err:.3f} %"


def ppe_laplacian_errors(precision, laplacian, amplitude):
    """RMS relative error of the PPE matrix's Laplacian of x^2 + 2 y^2 (lap = 6) over the
    interior, on the lattice jittered by ``amplitude`` l0. The surface threshold is lowered so
    that no jittered interior particle is taken for the free surface (whose rows hold p = 0)."""
    sim = build(precision, compressibility=0.0, laplacian=laplacian, surface_beta=0.5)
    x = jittered(sim, amplitude)
    sim.mps.compute_number_density(sim.scene.solver.surface_beta)
    ps = sim.pressure
    ps.assemble_rows(sim.dt)
    phi = x[:, 0] ** 2 + 2 * x[:, 1] ** 2
    ps.d.from_numpy(phi.astype(ps.d.to_numpy().dtype))
    ps.apply_matrix()
    lap = -ps.Ad.to_numpy().astype(np.float64)[interior(sim)] * 1000.0
    return np.sqrt(np.mean((lap - 6.0) ** 2)) / 6.0


def test_higher_order_laplacian_is_exact_on_the_lattice(precision):
    """The HL kernel, normalised on the lattice, gives a quadratic field's Laplacian exactly on a
    full lattice, as the standard one does (the paper's 1/n0 normalisation reads it 1.86x high
    at re = 3.1 l0: the pressure.py docstring)."""
    err = ppe_laplacian_errors(precision, "hl", 0.0)
    assert err < (1e-4 if precision == "float32" else 1e-10), f"HL off by {100 * err:.3g} %"
