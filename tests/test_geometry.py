"""geometry.inside against matplotlib's Path.contains_points, which built every layout before
it: the same sites inside, those on an edge or a vertex too, so no scene's particles move."""

from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.path import Path as MplPath

from taichi_dem_mps.config import SCENES_DIR, load_scene
from taichi_dem_mps.geometry import inside, lattice


def matplotlib_inside(polygon, gx, gy):
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    return MplPath(np.asarray(polygon, dtype=np.float64)).contains_points(pts).reshape(gx.shape)


def random_polygons(count, seed=0):
    """Star-shaped polygons both ways round, and self-crossing ones, their vertices on a 0.01 m
    grid so that many lattice sites fall on their edges."""
    rng = np.random.default_rng(seed)
    for k in range(count):
        m = int(rng.integers(3, 9))
        if k % 3 == 0:
            yield rng.uniform(-1, 1, (m, 2)).round(1)
            continue
        angle = np.sort(rng.uniform(0, 2 * np.pi, m))
        radius = rng.uniform(0.3, 1, m)
        poly = np.round(np.column_stack([radius * np.cos(angle), radius * np.sin(angle)]), 2)
        yield poly if k % 2 else poly[::-1]


def test_random_polygons_hold_the_sites_matplotlib_holds():
    gx, gy = lattice((-1, -1), (1, 1), 0.02)
    on_grid = (np.round(gx * 100 - 0.5) / 100, np.round(gy * 100 - 0.5) / 100)  # on edges, vertices
    for poly in random_polygons(150):
        for x, y in ((gx, gy), on_grid):
            np.testing.assert_array_equal(inside(SimpleNamespace(polygon=poly), x, y),
                                          matplotlib_inside(poly, x, y))


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENES_DIR.glob("*.toml")))
def test_every_shipped_region_holds_the_sites_matplotlib_holds(name):
    scene = load_scene(name)
    regions = [*scene.walls, *scene.gates, *(b.region for b in scene.fluids), *(f.region for f in scene.fills)]
    for l0 in (scene.solver.l0, 0.004, 0.0025):  # 0.004 puts sites on the 0.25 m edges of the column
        lower = np.min([np.min(r.polygon, axis=0) for r in regions], axis=0) - 2 * l0
        upper = np.max([np.max(r.polygon, axis=0) for r in regions], axis=0) + 2 * l0
        gx, gy = lattice(lower, upper, l0)
        for region in regions:
            np.testing.assert_array_equal(inside(region, gx, gy), matplotlib_inside(region.polygon, gx, gy))
