"""The trade-off benchmarks' scoring (tradeoff.py), on made-up gauge series: what the README's
preset table reports must be the error it names."""

import json

import numpy as np
import pytest

from taichi_dem_mps.config import load_scene
from taichi_dem_mps.packing import packing_key
from taichi_dem_mps.tradeoff import (FINE, MIXED, calm_noise, crests_over_seeds, crests_pooled, log_ticks, preset_rows,
                                     preset_verdict, score_slides, seed_changes, variant_file,
                                     write_preset_outputs)


def gauge_row(preset, scale, wall):
    t = np.linspace(0.0, 2.0, 201)
    eta = scale * 0.08 * np.exp(-((t - 1.3) / 0.1) ** 2)
    return {"label": f"slide {preset}", "preset": preset, "steps": 1, "gauge": np.column_stack([t, eta]),
            "first_crest_m": float(eta.max()), "wall_time_s": wall, "cpu_time_s": wall}


def test_scores_are_relative_to_the_reference_row():
    paper, balanced, fast = gauge_row("paper", 1.0, 600.0), gauge_row("balanced", 1.04, 50.0), gauge_row("fast", 0.8, 25.0)
    score_slides([balanced, paper, fast], ref=paper)
    assert paper["error"] == 0.0 and paper["crest_error"] == 0.0
    assert np.isclose(balanced["crest_error"], 0.04) and np.isclose(fast["crest_error"], -0.2)
    # RMS of a scaled pulse: |s - 1| times the pulse's own RMS over the window, over its crest
    t, eta = paper["gauge"].T
    pulse_rms = np.sqrt(np.mean(eta ** 2)) / eta.max()
    assert np.isclose(fast["error"], 0.2 * pulse_rms) and np.isclose(balanced["error"], 0.04 * pulse_rms)


def test_verdicts_name_the_issue_targets():
    paper, balanced, fast = gauge_row("paper", 1.0, 950.0), gauge_row("balanced", 1.04, 50.0), gauge_row("fast", 0.8, 25.0)
    score_slides([paper, balanced, fast], ref=paper)
    assert preset_verdict(paper) == "wall > 900 s"
    assert preset_verdict(balanced) == "wall <= 90 s, crest within 5 %"
    assert preset_verdict(fast) == "wall <= 30 s, crest outside 10 %"
    assert preset_verdict(fast, duration=2.0) == "crest outside 10 %"  # the wall targets are for 5 s
    assert preset_verdict({"preset": "fast", "failed": "exit 3"}) == "exit 3"


def stub_runs(monkeypatch, made):
    """run_variants with each run replaced by ``made``'s made-up row."""
    def run_variants(folder, specs, duration, reuse=False, threads=1, workers=1):
        return {name: made(folder, name, label, scene, changes, duration, reuse, threads)
                for name, label, scene, changes in specs}
    monkeypatch.setattr("taichi_dem_mps.tradeoff.run_variants", run_variants)


def test_preset_table_scores_against_paper_and_fine(tmp_path, monkeypatch):
    """preset_rows with the runs replaced by made-up rows: each row is scored against its own
    scene's paper and fine rows, and the table and plot are written."""
    scale = {"paper": 1.0, "balanced": 1.04, "fast": 0.8, "fine": 0.9}

    def made(folder, name, label, scene, changes, duration, reuse, threads):
        variant = name.split("-")[1]
        return gauge_row(variant, scale[variant], 10.0)

    stub_runs(monkeypatch, made)
    rows = preset_rows(tmp_path, ["cobbles"], ["paper", "balanced", "fast", "fine"], 2.0, reuse=True)
    by = {r["preset"]: r for r in rows}
    assert np.isclose(by["fast"]["crest_error"], -0.2) and np.isclose(by["fast"]["crest_vs_fine"], 0.8 / 0.9 - 1)
    assert np.isclose(by["paper"]["crest_vs_fine"], 1 / 0.9 - 1) and "crest_error" not in by["paper"]
    assert preset_verdict(by["fine"]) == "reference"
    assert by["fast"]["calm_noise_m"] < 1e-6  # the made-up pulse is still before 0.8 s
    table = write_preset_outputs(tmp_path / "out", rows, 2.0)
    assert "| cobbles | 0 | fast | 1 | 10.0 (10.0) | 0.0 | 64.0 | -20.0 % |" in table
    assert (tmp_path / "out" / "presets.png").is_file() and (tmp_path / "out" / "presets.csv").is_file()


def test_presets_over_piles_are_judged_on_their_mean_crest(tmp_path, monkeypatch):
    """With several seeds each run starts from its seed's pile (packing.seed), and each preset's
    mean crest is set against fine's on the same piles, with the standard error of the paired
    differences."""
    crest_scale = {("fast", 0): 1.10, ("fast", 1): 0.90, ("fast", 2): 1.05,
                   ("fine", 0): 1.00, ("fine", 1): 0.95, ("fine", 2): 1.00}
    asked = {}

    def made(folder, name, label, scene, changes, duration, reuse, threads):
        variant, seed = name.split("-")[1], int(name.split("seed")[1]) if "seed" in name else 0
        asked[name] = changes.get("packing", {}).get("seed", 0)
        return gauge_row(variant, crest_scale[variant, seed], 10.0)

    stub_runs(monkeypatch, made)
    rows = preset_rows(tmp_path, ["cobbles"], ["fast", "fine"], 2.0, reuse=True, seeds=(0, 1, 2))
    assert asked == {"cobbles-fast": 0, "cobbles-fine": 0, "cobbles-fast-seed1": 1, "cobbles-fine-seed1": 1,
                     "cobbles-fast-seed2": 2, "cobbles-fine-seed2": 2}
    by_seed = {(r["preset"], r["seed"]): r for r in rows}
    assert np.isclose(by_seed["fast", 1]["crest_vs_fine"], 0.90 / 0.95 - 1)  # each pile against its own fine run
    summary = {e["preset"]: e for e in crests_over_seeds(rows)}
    crest = 0.08  # gauge_row's pulse height at scale 1
    fast, fine = np.array([1.10, 0.90, 1.05]) * crest, np.array([1.00, 0.95, 1.00]) * crest
    assert np.isclose(summary["fast"]["mean_m"], fast.mean()) and np.isclose(summary["fast"]["sd_m"], fast.std(ddof=1))
    assert np.isclose(summary["fast"]["vs"]["fine"]["mean"], fast.mean() / fine.mean() - 1)
    assert np.isclose(summary["fast"]["vs"]["fine"]["se"], (fast - fine).std(ddof=1) / np.sqrt(3) / fine.mean())
    assert summary["fine"]["vs"] == {}
    table = write_preset_outputs(tmp_path / "out", rows, 2.0)
    assert "| cobbles | fast | 88.0, 72.0, 84.0 | 81.3 (8.3) | +3.4 % +/- 4.5 % |" in table


def test_presets_are_pooled_over_scenes_and_piles_against_each_reference_run(tmp_path, monkeypatch):
    """With fine and mixed both run, every preset is set against each on the piles they share:
    per scene on the mean crest, and over all (scene, pile) pairs on the mean of the relative
    differences, with its standard error. A pile a reference did not run is left out of its pairs."""
    crest_scale = {("sediment_fluid", "fast", 0): 1.10, ("sediment_fluid", "fast", 1): 0.90,
                   ("cobbles", "fast", 0): 0.50, ("cobbles", "fast", 1): 0.45,
                   ("sediment_fluid", "fine", 0): 1.00, ("sediment_fluid", "fine", 1): 1.00,
                   ("cobbles", "fine", 0): 0.40, ("cobbles", "fine", 1): 0.50,
                   ("sediment_fluid", "mixed", 0): 1.20, ("sediment_fluid", "mixed", 1): 1.00,
                   ("cobbles", "mixed", 0): 0.50}

    def made(folder, name, label, scene, changes, duration, reuse, threads):
        variant, seed = name.split("-")[1], changes.get("packing", {}).get("seed", 0)
        if (scene, variant, seed) not in crest_scale:
            return {"label": label, "failed": "exit 3"}
        return gauge_row(variant, crest_scale[scene, variant, seed], 10.0)

    stub_runs(monkeypatch, made)
    rows = preset_rows(tmp_path, ["sediment_fluid", "cobbles"], ["fast", "fine", "mixed"], 2.0, reuse=True, seeds=(0, 1))
    pooled = {ref: {e["preset"]: e for e in crests_pooled(rows, ref)} for ref in ("fine", "mixed")}
    vs_fine = np.array([1.10 / 1.00, 0.90 / 1.00, 0.50 / 0.40, 0.45 / 0.50]) - 1
    assert pooled["fine"]["fast"]["pairs"] == 4 and np.isclose(pooled["fine"]["fast"]["mean"], vs_fine.mean())
    assert np.isclose(pooled["fine"]["fast"]["se"], vs_fine.std(ddof=1) / 2)
    vs_mixed = np.array([1.10 / 1.20, 0.90 / 1.00, 0.50 / 0.50]) - 1  # mixed did not finish cobbles seed 1
    assert pooled["mixed"]["fast"]["pairs"] == 3 and np.isclose(pooled["mixed"]["fast"]["mean"], vs_mixed.mean())
    assert np.isclose(pooled["mixed"]["fine"]["mean"], np.mean([1.00 / 1.20, 1.00 / 1.00, 0.40 / 0.50]) - 1)
    per_scene = {(e["scene"], e["preset"]): e for e in crests_over_seeds(rows, ("fine", "mixed"))}
    assert np.isclose(per_scene["sediment_fluid", "fast"]["vs"]["mixed"]["mean"], 2.00 / 2.20 - 1)
    assert "mixed" not in per_scene["cobbles", "fast"]["vs"]  # one pair is no standard error
    table = write_preset_outputs(tmp_path / "out", rows, 2.0)
    assert "| sediment_fluid | fast | 88.0, 72.0 | 80.0 (11.3) | +0.0 % +/- 10.0 % | -9.1 % +/- 0.0 % |" in table
    assert f"| fast | mixed | 3 | {100 * vs_mixed.mean():+.1f} % +/- {100 * vs_mixed.std(ddof=1) / np.sqrt(3):.1f} % |" in table
    saved = json.loads((tmp_path / "out" / "crests_over_seeds.json").read_text())
    assert saved["pooled"]["fine"][0] == pooled["fine"]["fast"]


def test_calm_noise_is_the_rms_before_any_wave():
    row = gauge_row("paper", 1.0, 600.0)
    t = row["gauge"][:, 0]
    row["gauge"][:, 1] += np.where(t <= 0.8, 0.004 * np.sign(np.sin(40.0 * t) + 1e-9), 0.0)
    assert np.isclose(calm_noise(row), 0.004, rtol=1e-6)


@pytest.mark.parametrize("lo, hi", [(2.3, 3.2), (11.0, 31.0), (1.2, 900.0), (0.04, 0.05)])
def test_wall_time_axis_gets_three_to_eight_ticks_inside_it(lo, hi):
    ticks = log_ticks(lo, hi)
    assert 3 <= len(ticks) <= 8, ticks
    assert all(lo <= t <= hi for t in ticks) and ticks == sorted(ticks)


def test_the_mixed_reference_runs_fines_pile_at_a_short_step_on_the_mixed_source(tmp_path):
    """bench presets --presets ... mixed: the same pile as fine's and the presets' (seed 1
    here), at dt = 0.1 ms on the mixed pressure source."""
    mixed = load_scene(variant_file(tmp_path, "m", "sediment_fluid", seed_changes(MIXED, 1), 2.0))
    fine = load_scene(variant_file(tmp_path, "f", "sediment_fluid", seed_changes(FINE, 1), 2.0))
    assert (mixed.solver.dt, mixed.solver.pressure_source, mixed.packing.seed) == (1e-4, "mixed", 1)
    assert packing_key(mixed) == packing_key(fine)


def test_variants_run_as_ensemble_members_and_finished_ones_are_reused(tmp_path):
    """run_variants (the benches' way to run their variants) on real runs: a variant that runs
    gives its row, one that blows up gives 'exit 3', and a second call reads the finished run
    instead of making it again, while the failed one runs again."""
    from taichi_dem_mps.tradeoff import run_variants
    specs = [("dam-coarse", "coarse", "dam_break", {"solver": {"l0": 0.02}}),
             ("dam-blowup", "blowup", "dam_break", {"solver": {"l0": 0.02, "max_speed": 0.01}})]
    rows = run_variants(tmp_path, specs, 0.05, reuse=True)
    assert rows["dam-coarse"]["steps"] > 0 and "error" in rows["dam-coarse"]
    assert rows["dam-blowup"] == {"label": "blowup", "failed": "exit 3"}
    summary = tmp_path / "dam-coarse" / "summary.json"
    written = summary.stat().st_mtime_ns
    again = run_variants(tmp_path, specs, 0.05, reuse=True)
    assert summary.stat().st_mtime_ns == written and again["dam-coarse"]["steps"] == rows["dam-coarse"]["steps"]
    assert again["dam-blowup"]["failed"] == "exit 3"
