"""Particle output for ParaView: one VTK unstructured-grid file (.vtu) per sample, points with a
vertex cell each, and a ``NAME.vtu.series`` index giving each file's simulated time (ParaView
reads the series as one time-varying data set).

The files are written by meshio, a maintained mesh I/O library: the XML, the binary encoding and
the VTK cell types are its job, not ours.
"""

import json
from pathlib import Path

import meshio
import numpy as np

from .outputs import written_whole
from .particles import REMOVED

FIELDS = ("p", "n", "kind", "body", "surface", "rho")


class VTKSeries:
    def __init__(self, out_dir, name):
        self.dir = Path(out_dir)
        self.name = name
        self.files = []

    def write(self, t, snap):
        keep = snap["kind"] != REMOVED
        x = snap["x"][keep]
        points = np.column_stack([x, np.zeros(len(x))])
        data = {key: np.asarray(snap[key])[keep] for key in FIELDS}
        data["velocity"] = np.column_stack([snap["v"][keep], np.zeros(len(x))])
        data["speed"] = np.linalg.norm(snap["v"][keep], axis=1)
        mesh = meshio.Mesh(points, [("vertex", np.arange(len(x)).reshape(-1, 1))], point_data=data)
        fname = f"{self.name}_{len(self.files):06d}.vtu"
        with written_whole(self.dir / fname) as tmp:
            mesh.write(tmp)
        self.files.append({"name": fname, "time": float(t)})

    def close(self):
        index = {"file-series-version": "1.0", "files": self.files}
        with written_whole(self.dir / f"{self.name}.vtu.series") as tmp:
            tmp.write_text(json.dumps(index, indent=1))
