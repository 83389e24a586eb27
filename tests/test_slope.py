"""A flat slab (8 x 2 particles: too long to tip over) on a 20 degree slope drawn on the lattice
(a staircase of wall particles): it stays put when the friction coefficient exceeds
tan 20 deg = 0.364 and slides when it is below. The DEM contacts take the wall's drawn normal, so
the staircase's steps do not hold a clast that friction would let go (with centre-to-centre
normals 10 of the landslide's 25 cobbles stayed on the slope). A round 12-particle cobble rolls
down whatever the friction, as a round stone does. The contacts are overdamped here so that the
slab lands without bouncing: with the drop test's restitution (0.76) it hops down the slope."""

import math

import numpy as np
import pytest

from taichi_dem_mps.config import scene_from_dict
from taichi_dem_mps.solver import Simulation

SLOPE = math.radians(20.0)


def slope_scene(mu_f):
    # bed y = -x tan 20 deg for x < 0 (toe at x = 0), flat beyond; the clast sits on the bed
    top = 0.6 * math.tan(SLOPE)
    return scene_from_dict({
        "name": "slope", "duration": 0.6,
        # the landslide scenes' solver settings (scenes/common/landslide_tank.toml)
        "solver": {"l0": 0.01, "dt": 1e-3, "pressure_gradient": "constraint", "re_number_density": 3.1,
                   "relaxation": 0.1},
        "materials": {"stone": {"density": 2650.0, "viscosity": 1e-6, "phase": "sediment"}},
        "walls": [{"polygon": [[-0.7, -0.1], [0.3, -0.1], [0.3, 0.3], [0.2, 0.3], [0.2, 0.0], [0.0, 0.0],
                               [-0.6, top], [-0.6, 0.4], [-0.7, 0.4]]}],
        "bodies": [{"material": "stone", "mask": ["########", "########"], "origin": [-0.445, 0.185]}],
        # overdamped contacts (zeta >> 1): the slab lands and lies down without bouncing, so what is
        # measured is friction alone (with the drop test's restitution 0.76 it hops down the slope)
        "dem": {"mu_f": mu_f, "eta_n": 3000.0},
    })


def run(mu_f):
    """Centre of the slab at t = 0, after landing (0.2 s), at 0.4 s and at 0.6 s."""
    sim = Simulation(slope_scene(mu_f))
    members = sim.layout.body == 0
    centres = [sim.particles.x.to_numpy()[members].mean(axis=0)]
    for t in (0.2, 0.4, 0.6):
        sim.advance_to(t)
        centres.append(sim.particles.x.to_numpy()[members].mean(axis=0))
    return centres


@pytest.mark.parametrize("mu_f", [0.5, 1.0])
def test_clast_comes_to_rest_on_the_slope_when_friction_holds_it(mu_f):
    start, landed, later, end = run(mu_f)
    assert abs(landed[0] - start[0]) < 0.02  # it falls ~3 cm onto the bed, and little along it
    assert np.linalg.norm(end - later) < 1e-3  # at rest: under 1 mm in the last 0.2 s


def test_clast_slides_down_the_staircase_when_friction_cannot_hold_it():
    start, landed, later, end = run(0.2)
    moved = end - landed
    assert moved[0] > 0.1 and moved[1] < 0  # down the slope, towards the toe
    # sliding, and accelerating: it covers more in the last 0.2 s than in the 0.2 s before
    assert np.linalg.norm(end - later) > 1.2 * np.linalg.norm(later - landed)
