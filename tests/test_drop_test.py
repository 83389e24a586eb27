"""The paper's fig. 3 drop test with the default DEM constants: a 12-particle cluster dropped in
air onto a wall of MPS solid particles rebounds with restitution 0.76 +/- 0.03."""

import csv
import json

import numpy as np

from taichi_dem_mps.scene import main


def test_drop_test_restitution_and_outputs(tmp_path):
    out = tmp_path / "drop_test"
    assert main(["drop_test", "--out", str(out), "--no-video", "--quiet"]) == 0
    with open(out / "rebounds.csv") as fh:
        rows = list(csv.DictReader(fh))
    heights = np.array([float(r["apex_height"]) for r in rows])
    assert heights[0] > 0.09, "released about 0.1 m above its first touch"
    assert np.all(np.diff(heights) < 0), "every rebound is lower than the one before"
    e = np.sqrt(heights[1:] / heights[:-1])
    assert len(e) >= 4
    # the first bounces, well above the resolution of the 1 ms samples
    assert np.all(np.abs(e[:4] - 0.76) <= 0.03), f"restitution per bounce {np.round(e[:4], 3)}"
    assert (out / "rebounds.png").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["particles"]["body"] == 12
    assert "dem_contacts" in summary["stage_profile"] and "rigid_projection" in summary["stage_profile"]
    # the run ends with the first step that reaches its duration, and says so
    assert summary["duration_s"] <= summary["simulated_time_s"] < summary["duration_s"] + summary["dt_max_s"] + 1e-12
