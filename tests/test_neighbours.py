"""The cell-linked list finds exactly the pairs a brute-force search finds."""

import numpy as np
import pytest

from taichi_dem_mps import runtime
from taichi_dem_mps.neighbours import CellList, NeighbourOverflow
from taichi_dem_mps.particles import DUMMY, WATER, Particles

RADIUS = 0.031
LOWER = (0.0, 0.0)
UPPER = (0.4, 0.3)


def make_store(x, kind, precision):
    real = runtime.init("cpu", precision)
    n = len(x)
    pt = Particles(n, real)
    pt.load(x, np.zeros_like(x), kind, np.full(n, 1000.0), np.full(n, 1e-3), np.full(n, -1))
    return pt


def brute_force(x, kind, radius):
    """All pairs with |r|^2 < radius^2, evaluated in the store's own precision so pairs at
    exactly the cut-off (the lattice and edge layouts have many) are judged the same way."""
    r = x[:, None, :] - x[None, :, :]
    d2 = (r * r).sum(axis=-1, dtype=x.dtype)
    r2 = x.dtype.type(radius) * x.dtype.type(radius)
    out = []
    for i in range(len(x)):
        if kind[i] == DUMMY:
            out.append(set())
        else:
            js = np.flatnonzero(d2[i] < r2)
            out.append(set(int(j) for j in js if j != i))
    return out


def listed(cells, n):
    nbr = cells.nbr.to_numpy()
    cnt = cells.nbr_count.to_numpy()
    return [set(int(j) for j in nbr[i, :cnt[i]]) for i in range(n)]


def layouts():
    rng = np.random.default_rng(7)
    random = rng.uniform([-0.02, -0.02], [0.42, 0.45], size=(900, 2))  # some outside the grid
    # particles exactly on cell edges and on the grid's own edges
    edges = np.array([[i * RADIUS, j * RADIUS] for i in range(4) for j in range(4)]
                     + [[UPPER[0], 0.1], [0.0, UPPER[1]], [UPPER[0], UPPER[1]], [LOWER[0], LOWER[1]]])
    l0 = 0.01
    gx, gy = np.meshgrid((np.arange(40) + 0.5) * l0, (np.arange(30) + 0.5) * l0)
    lattice = np.column_stack([gx.ravel(), gy.ravel()])
    return {"random": np.vstack([random, edges]), "lattice": lattice}


@pytest.mark.parametrize("name", ["random", "lattice"])
def test_lists_equal_brute_force(name, precision):
    x = layouts()[name]
    kind = np.full(len(x), WATER, dtype=np.int32)
    kind[::7] = DUMMY  # dummies get no list but are found as neighbours
    pt = make_store(x, kind, precision)
    cells = CellList(pt, LOWER, UPPER, RADIUS, max_neighbours=64)
    cells.build()
    x_stored = pt.x.to_numpy()  # the positions the kernels saw, in their precision
    expected = brute_force(x_stored, kind, RADIUS)
    got = listed(cells, len(x))
    mismatched = [i for i in range(len(x)) if got[i] != expected[i]]
    assert not mismatched, f"{len(mismatched)} particles differ, e.g. {mismatched[:5]}"
    assert sum(len(s) for s in expected) > 0


def test_overflow_is_reported():
    x = np.zeros((80, 2)) + 0.1  # all on one spot
    pt = make_store(x, np.full(80, WATER, dtype=np.int32), "float64")
    cells = CellList(pt, LOWER, UPPER, RADIUS, max_neighbours=16)
    with pytest.raises(NeighbourOverflow, match="79 neighbours"):
        cells.build()
