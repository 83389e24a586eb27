"""ParaView output: the VTK files load back with the same library, with every particle and field."""

import json

import meshio
import numpy as np

from taichi_dem_mps.scene import main


def test_vtk_series_loads_back(tmp_path):
    out = tmp_path / "drop"
    assert main(["drop_test", "--out", str(out), "--duration", "0.1", "--fps", "50",
                 "--no-video", "--vtk", "--quiet"]) == 0
    index = json.loads((out / "vtk" / "drop_test.vtu.series").read_text())
    times = [f["time"] for f in index["files"]]
    assert len(times) == 6 and np.allclose(times, np.arange(6) * 0.02, atol=1.5e-3)
    summary = json.loads((out / "summary.json").read_text())
    n = sum(summary["particles"].values())
    first = meshio.read(out / "vtk" / index["files"][0]["name"])
    last = meshio.read(out / "vtk" / index["files"][-1]["name"])
    assert len(first.points) == n == len(last.points)
    for key in ("p", "kind", "body", "velocity", "speed"):
        assert key in last.point_data
    body = last.point_data["body"] >= 0
    assert body.sum() == 12
    # the clast has fallen 0.5 g t^2 in 0.1 s (it is still in the air)
    drop = first.points[body, 1].mean() - last.points[body, 1].mean()
    assert abs(drop - 0.5 * 9.81 * times[-1] ** 2) < 2e-3
    assert np.all(last.point_data["speed"][body] > 0.9)
