"""The paper's experiment (its figs. 4 and 5) at the default settings, from packings computed
afresh (each test session has its own cache), on one thread: bit-for-bit repeatable on one host
(another CPU rounds differently, and the chaotic piles then differ in detail).

What the paper found, asserted here: the first wave at the gauge is highest for sediment fluid
alone, lower for each mixture (on average over three piles of each: one pile's crest is chaotic),
lowest for cobbles alone; the cobbles' deposit lies nearer the toe than the sediment fluid's,
which runs further offshore (over the same three piles). And in every scene: no particle leaves the tank, no NaN, every clast
keeps its particles and its shape; the simulated wave height is within a factor 2.5 of Heller &
Hager's estimate from the slide at entry.

Every first crest of a slide with sediment fluid reaches the gauge at x = 1 m by 1.4 s, so their
ranking runs go 2 s; cobbles alone, whose first wave can come in two pulses, go 2.5 s
(RANKING_DURATIONS). The full 5 s runs (where the deposits come to rest) are marked slow, and
they check that the first 2 s (2.5 s) of a 5 s run give the whole run's first crest.
"""

import csv
import json

import numpy as np
import pytest

from taichi_dem_mps import scene as scene_cli
from taichi_dem_mps.diagnostics import first_crest
from taichi_dem_mps.particles import moving_mask

LANDSLIDES = ("sediment_fluid", "sediment_fluid_cobbles", "sediment_fluid_cobbles_gravel", "cobbles")
WITH_SEDIMENT_FLUID = LANDSLIDES[:3]
# s: the slides with sediment fluid crest at the gauge by 1.4 s. Cobbles alone enter
# intermittently: on one host pile 0's first wave came in two pulses, 23.1 mm at 1.80 s and
# 27.5 mm at 2.34 s, the surface staying above still water between them (one wave by
# diagnostics.first_crest's rule), so their runs go on to 2.5 s.
RANKING_DURATIONS = {"sediment_fluid": 2.0, "sediment_fluid_cobbles": 2.0,
                     "sediment_fluid_cobbles_gravel": 2.0, "cobbles": 2.5}
RANKING_DURATION = min(RANKING_DURATIONS.values())  # what every ranking run reaches
GAUGE = "eta_1.000"

# One pile's first crest moves by 15 % and more with how the pile happened to settle, and each
# mixture has come out above sediment fluid alone from one pile or another. So the ranking is
# taken over three piles of each slide: the session's (seed 0) and two other realisations.
PILE_SEEDS = (1, 2)


def run_landslide(root, name, duration, seed=0):
    """One thread: bit-for-bit what the documented figures were measured with."""
    folder = root / (name if seed == 0 else f"{name}-seed{seed}")
    code = scene_cli.main([name, "--out", str(folder), "--no-video", "--quiet", "--threads", "1",
                           "--duration", str(duration), "--cache", str(root / "cache"),
                           "--packing-seed", str(seed), "--final-state"])
    assert code == 0
    return folder, json.loads((folder / "summary.json").read_text()), np.load(folder / "final_state.npz")


@pytest.fixture(scope="session")
def ranking_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("landslides")
    return root, {name: run_landslide(root, name, RANKING_DURATIONS[name]) for name in LANDSLIDES}


@pytest.fixture(scope="session")
def full_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("landslides_5s")
    return {name: run_landslide(root, name, 5.0) for name in LANDSLIDES}


@pytest.fixture(scope="session")
def full_deposits_over_piles(tmp_path_factory, full_runs):
    """The 5 s deposits of cobbles alone and of sediment fluid alone from the session's pile and
    PILE_SEEDS' piles."""
    root = tmp_path_factory.mktemp("landslides_5s_piles")
    return {name: [full_runs[name][1]["deposit"]] + [run_landslide(root, name, 5.0, seed)[1]["deposit"]
                                                     for seed in PILE_SEEDS]
            for name in ("cobbles", "sediment_fluid")}


def crest(summary):
    return summary["gauges"][GAUGE]["first_crest_height_m"]


def test_every_slide_with_sediment_fluid_makes_a_higher_first_wave_than_cobbles_alone(ranking_runs):
    heights = {name: crest(s) for name, (_, s, _) in ranking_runs[1].items()}
    assert all(h is not None and h > 0 for h in heights.values()), heights
    for name in WITH_SEDIMENT_FLUID:
        assert heights[name] > heights["cobbles"], heights


@pytest.fixture(scope="session")
def summaries_over_piles(ranking_runs):
    """The 2 s summaries of the session's pile and of PILE_SEEDS' piles, per slide the
    comparisons over piles need."""
    root, runs = ranking_runs
    return {name: [runs[name][1]] + [run_landslide(root, name, RANKING_DURATIONS[name], seed)[1] for seed in PILE_SEEDS]
            for name in WITH_SEDIMENT_FLUID + ("cobbles",)}


@pytest.mark.parametrize("mixture", ["sediment_fluid_cobbles", "sediment_fluid_cobbles_gravel"])
def test_sediment_fluid_alone_makes_a_higher_first_wave_than_the_mixture(summaries_over_piles, mixture):
    crests = {name: [crest(s) for s in summaries_over_piles[name]] for name in ("sediment_fluid", mixture)}
    assert np.mean(crests["sediment_fluid"]) > np.mean(crests[mixture]), crests


def assert_invariants(summary, state):
    x = state["x"]
    assert np.isfinite(x).all() and np.isfinite(state["v"]).all()
    lower, upper = summary["tank"]["lower"], summary["tank"]["upper"]
    moving = moving_mask(state["kind"])
    assert (x[moving, 0] > lower[0]).all() and (x[moving, 0] < upper[0]).all() and (x[moving, 1] > lower[1]).all()
    assert moving.sum() == sum(summary["particles"][k] for k in ("water", "sediment", "body"))
    body = state["body"]
    for b in range(int(body.max()) + 1):
        members = np.flatnonzero(body == b)
        d_now = np.linalg.norm(x[members, None] - x[None, members], axis=-1)
        d_start = np.linalg.norm(state["x0"][members, None] - state["x0"][None, members], axis=-1)
        np.testing.assert_allclose(d_now, d_start, atol=1e-9)


@pytest.mark.parametrize("name", LANDSLIDES)
def test_landslide_invariants(ranking_runs, name):
    _, summary, state = ranking_runs[1][name]
    assert_invariants(summary, state)


@pytest.mark.parametrize("name", LANDSLIDES)
def test_default_landslides_stay_clear_of_the_correction_limiter(ranking_runs, name):
    """On the default preset no correction moved a particle past 0.09 l0 in a step: 0.043-0.091 l0
    over 18 piles of the three clast scenes, 0.046-0.077 l0 over pile 0 of all four
    (docs/validation.md). The limiter's 0.2 l0 (solver.max_correction_shift) is for fluid
    squeezed far past its spacing, and shortens nothing in these runs."""
    _, summary, _ = ranking_runs[1][name]
    assert summary["pressure_corrections_capped"] == 0
    assert summary["largest_correction_shift_l0"] < 0.15


def heller_hager_ratio(summary):
    hh = summary["heller_hager_2010"][GAUGE]
    return hh["simulated_max_wave_height_m"] / hh["wave_height_m"]


@pytest.mark.parametrize("name", WITH_SEDIMENT_FLUID)
def test_wave_height_is_within_heller_hager_bounds(ranking_runs, name):
    """A factor 2.5 for the slides with sediment fluid (SPEC 8: Heller & Hager is fitted on 30-90
    degree slopes, a sanity bound at 20), over the first wave (2 s)."""
    assert 1 / 2.5 <= heller_hager_ratio(ranking_runs[1][name][1]) <= 2.5


def test_cobbles_alone_make_a_lower_wave_than_heller_hager_within_an_order_of_magnitude(ranking_runs):
    """Cobbles alone are no dense granular slide: the pile of clasts (mu_f = 0.5 > tan 20 deg, it
    cannot slide) topples in as it happened to settle, water flows through its voids, and its
    'thickness at entry', which the estimate takes as the slide's, is that of a toppling heap.
    Over the piles settled so far it made 0.27-0.64 of the estimate, below it every time.
    Asserted: below the estimate, within an order of magnitude of it (SPEC 8's use of it)."""
    assert 0.1 <= heller_hager_ratio(ranking_runs[1]["cobbles"][1]) < 1.0


def crest_from_gauges_csv(folder, until=None):
    """The first crest recomputed from the series a run wrote (gauges.csv), not its summary."""
    with open(folder / "gauges.csv", newline="") as fh:
        rows = np.array([[float(row["t"]), float(row[GAUGE])] for row in csv.DictReader(fh)])
    if until is not None:
        rows = rows[rows[:, 0] <= until + 1e-9]
    return first_crest(rows[:, 0], rows[:, 1])[1]


def test_compare_reuses_the_runs_and_draws_figs_4_and_5(ranking_runs):
    """compare reads the finished runs (it runs nothing: no summary is rewritten), tabulates each
    scene's first crest as its gauge series gives it, and draws both figures."""
    import imageio.v3 as iio
    from taichi_dem_mps import compare
    root, runs = ranking_runs
    written = {name: (folder / "summary.json").stat().st_mtime_ns for name, (folder, _, _) in runs.items()}
    assert compare.main(["--renders", str(root), "--duration", str(RANKING_DURATION)]) == 0
    assert {name: (folder / "summary.json").stat().st_mtime_ns for name, (folder, _, _) in runs.items()} == written
    table = json.loads((root / "compare" / "compare.json").read_text())
    for name, (folder, _, _) in runs.items():
        assert table[name]["first_crest_height_m"] == pytest.approx(crest_from_gauges_csv(folder), rel=1e-6)
    rows = (root / "compare" / "compare.md").read_text().splitlines()[2:]
    assert [row.split(" | ")[0] for row in rows] == [f"| `{name}`" for name in LANDSLIDES]
    for fig in ("fig4_snapshots.png", "fig5_gauges.png"):
        image = iio.imread(root / "compare" / fig)
        assert image.shape[0] > 200 and image.shape[1] > 400 and image.std() > 10


@pytest.mark.slow
@pytest.mark.parametrize("name", LANDSLIDES)
def test_five_second_landslide_invariants_and_its_first_2_s_crest(full_runs, name):
    """The whole run stays in the tank with its clasts intact, and the first crest read from its
    first 2 s is the whole run's: a 2 s run shows it."""
    folder, summary, state = full_runs[name]
    assert summary["simulated_time_s"] >= 5.0 - 1e-9  # the step that reaches 5 s ends it
    assert_invariants(summary, state)
    assert crest_from_gauges_csv(folder, until=RANKING_DURATIONS[name]) == pytest.approx(crest(summary), rel=1e-6)


def assert_cobbles_nearer_the_toe(cobbles, fluid):
    """``cobbles``, ``fluid``: the deposits of each slide's piles. On average over them the
    cobbles' centroid is nearer the toe (x = 0) and every sediment fluid deposit reaches further
    offshore than every cobble deposit. One pile's 2 s centroid is a chaotic sample: the same
    code has given the cobbles -0.19 m on one host and -0.44 m (part of the pile still up the
    slope) on another, whose CPU rounds differently."""
    centroid = {name: np.mean([abs(d["centroid_m"][0]) for d in deposits])
                for name, deposits in (("cobbles", cobbles), ("fluid", fluid))}
    assert centroid["cobbles"] < centroid["fluid"], (cobbles, fluid)
    assert min(d["x_max_m"] for d in fluid) > max(d["x_max_m"] for d in cobbles), (cobbles, fluid)


def test_at_2_s_cobbles_stay_near_the_toe_and_sediment_fluid_has_run_offshore(summaries_over_piles):
    deposits = {name: [s["deposit"] for s in summaries_over_piles[name]] for name in ("cobbles", "sediment_fluid")}
    assert_cobbles_nearer_the_toe(deposits["cobbles"], deposits["sediment_fluid"])


@pytest.mark.slow
def test_cobbles_pile_near_the_toe_and_sediment_fluid_runs_offshore(full_deposits_over_piles):
    assert_cobbles_nearer_the_toe(full_deposits_over_piles["cobbles"], full_deposits_over_piles["sediment_fluid"])


@pytest.mark.slow
@pytest.mark.parametrize("name", LANDSLIDES)
def test_five_second_wave_height_is_within_heller_hager_bounds(full_runs, name):
    """Over the whole run, the end wall's reflection included: as over the first wave."""
    lower, upper = (0.1, 1.0) if name == "cobbles" else (1 / 2.5, 2.5)
    assert lower <= heller_hager_ratio(full_runs[name][1]) <= upper
