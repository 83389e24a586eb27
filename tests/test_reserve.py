"""Clasts added while a simulation runs: the reserve of pool particles and spare body slots."""

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene, scene_from_dict
from taichi_dem_mps.particles import BODY, REMOVED, WATER
from taichi_dem_mps.reserve import DISPLACE_WITHIN, STONE, DropRefused, Reserve, drop_clast
from taichi_dem_mps.rigid import compact_cluster
from taichi_dem_mps.solver import Simulation

from conftest import scene_dict

L0 = 0.01
G = 9.81


def box(**reserve):
    """The conftest box (water to 0.3 m in a 0.4 m x 0.5 m tank) with a small reserve."""
    return Simulation(scene_from_dict(scene_dict()), threads=1, reserve=Reserve(**reserve))


def kinds(sim):
    k = sim.particles.kind.to_numpy()
    return {name: int((k == code).sum()) for name, code in (("water", WATER), ("body", BODY),
                                                            ("removed", REMOVED))}


def members(sim, b):
    s = sim.particles.snapshot()
    return s["x"][s["body"] == b], s["v"][s["body"] == b]


def test_an_unused_reserve_changes_nothing():
    scene = scene_from_dict(scene_dict())
    plain = Simulation(scene, threads=1)
    n = plain.particles.n_particles
    plain.advance_to(0.02)
    x_plain = plain.particles.x.to_numpy()
    kept = Simulation(scene, threads=1, reserve=Reserve(bodies=2, particles=24))
    assert kept.particles.n_particles == n + 24
    kept.advance_to(0.02)
    assert kept.steps == plain.steps
    assert np.array_equal(kept.particles.x.to_numpy()[:n], x_plain)
    assert kinds(kept)["removed"] == 24


def test_drops_become_bodies_of_the_clast_material_and_fall_freely():
    sim = box(bodies=3, particles=24)
    before = kinds(sim)
    b0 = drop_clast(sim, 12, (0.2, 0.42))
    b1 = drop_clast(sim, 4, (0.08, 0.45))
    assert (b0, b1) == (0, 1) and sim.bodies.n_live == 2
    after = kinds(sim)
    assert after["body"] == 16 and after["removed"] == before["removed"] - 16
    assert after["water"] == before["water"]  # dropped in the air above the water
    x0, _ = members(sim, b0)
    expected = compact_cluster(12, L0, (0.2, 0.42), lattice_origin=(0.5 * L0, 0.5 * L0))
    assert np.allclose(np.sort(x0, axis=0), np.sort(expected, axis=0), atol=1e-12)
    assert np.allclose(sim.particles.rho.to_numpy()[sim.particles.body.to_numpy() >= 0], STONE.density)
    gaps = np.linalg.norm(x0[:, None] - x0[None], axis=-1)
    sim.advance_to(0.1)  # the cobble's lowest disc is 0.1 m above the water: still in the air
    x1, v1 = members(sim, b0)
    assert np.allclose(np.linalg.norm(x1[:, None] - x1[None], axis=-1), gaps, atol=1e-9)
    assert v1[:, 1].mean() == pytest.approx(-G * sim.t, rel=0.01)
    assert np.abs(v1[:, 0]).max() < 1e-9


def test_refused_drops_change_nothing():
    sim = box(bodies=2, particles=16)
    drop_clast(sim, 12, (0.2, 0.42))
    state = kinds(sim), sim.bodies.n_live
    for centre, why in (((-0.05, 0.2), "inside a wall"), ((0.6, 0.2), "outside the tank"),
                        ((0.21, 0.43), "overlaps")):
        with pytest.raises(DropRefused, match=why):
            drop_clast(sim, 4, centre)
        assert (kinds(sim), sim.bodies.n_live) == state
    with pytest.raises(DropRefused, match="reserve is used up"):
        drop_clast(sim, 12, (0.1, 0.45))  # a slot is left, but only 4 pool particles
    assert (kinds(sim), sim.bodies.n_live) == state


def test_a_clast_dropped_into_water_displaces_the_water_inside_it():
    sim = box(bodies=1, particles=12)
    water = kinds(sim)["water"]
    b = drop_clast(sim, 12, (0.2, 0.15))
    assert kinds(sim)["water"] == water - 12  # the water is still on the lattice: 12 sites
    s = sim.particles.snapshot()
    fluid = s["x"][s["kind"] == WATER]
    x, _ = members(sim, b)
    assert np.linalg.norm(fluid[:, None] - x[None], axis=-1).min() >= DISPLACE_WITHIN * L0
    sim.advance_to(0.02)  # and the run goes on
    assert np.isfinite(sim.particles.x.to_numpy()).all()


def test_a_dropped_clast_moves_exactly_like_one_the_scene_placed():
    """drop_test's cobble starts at (0.2, 0.12); the same cobble dropped at (0.1, 0.12) sits on the
    same floor, so it must fall, bounce and settle the same way (DEM contacts and all)."""
    sim = Simulation(load_scene("drop_test"), reserve=Reserve(bodies=1, particles=12))
    b = drop_clast(sim, 12, (0.1, 0.12))
    bodies = sim.bodies
    assert bodies.mass[b] == pytest.approx(bodies.mass[0], rel=1e-12)
    assert bodies.inertia[b] == pytest.approx(bodies.inertia[0], rel=1e-12)
    lowest = []
    for t in np.arange(0.05, 0.4, 0.05):
        sim.advance_to(t)
        com = bodies.com.to_numpy()
        assert com[b, 1] == pytest.approx(com[0, 1], abs=1e-9)
        assert com[b, 0] - com[0, 0] == pytest.approx(-0.1, abs=1e-9)
        lowest.append(members(sim, b)[0][:, 1].min())
    assert min(lowest) > 0.0  # held by the floor's discs (touching at 0.005 m), not through it


def test_friction_can_be_changed_while_running():
    sim = box(bodies=1, particles=12)
    sim.dem.set_friction(0.2)
    assert sim.dem.mu_f == pytest.approx(0.2)
    with pytest.raises(ValueError, match="mu_f"):
        sim.dem.set_friction(-1.0)
