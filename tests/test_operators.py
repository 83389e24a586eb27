"""MPS operators on a lattice, through the stages that use them: the pressure gradient of the
correction step, the Laplacian of the viscosity step and of the pressure Poisson matrix."""

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene, scene_from_dict
from taichi_dem_mps.particles import BODY, SEDIMENT, WATER
from taichi_dem_mps.solver import Simulation

from conftest import scene_dict


def build(precision, **solver):
    data = scene_dict(precision=precision, **solver)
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
