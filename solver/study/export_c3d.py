"""Write MKO results back to C3D: model-derived markers and knee kinematics.

Markers of each model are written as ``<model>:<marker>`` points (mm). Knee
kinematics are written the way Vicon stores angles, as pseudo-points in the POINT
block whose three coordinates are numbers to read as they are:
``<model>:KneeAngles`` (EF, AA, IER in degrees) and ``<model>:KneeDisplacements``
(LM, AP, PD in millimetres), in the project's stored sign convention. Frames a model
could not solve are gaps (residual -1).
"""

from __future__ import annotations

import numpy as np

from ..trials.c3d import read_c3d, write_c3d


def export_c3d(path, results, prepared, models=None):
    """Write the model-derived markers and U of ``results`` (solve frames) to ``path``."""
    labels, cols = [], []
    for code in models or list(results.runs):
        run = results.runs[code]
        x = run.result.x
        markers = prepared.model.markers_from_x(np.nan_to_num(x))
        markers[~np.all(np.isfinite(x), axis=1)] = np.nan
        for j, lab in enumerate(prepared.model.marker_names):
            labels.append(f"{code}:{lab}")
            cols.append(markers[:, j])
        # Numbers written in the file's unit (mm) must read as deg and mm: divide by 1000.
        labels += [f"{code}:KneeAngles", f"{code}:KneeDisplacements"]
        cols += [run.result.U[:, :3] / 1000.0, run.result.U[:, 3:] / 1000.0]
    rate = prepared.trial.rate
    write_c3d(path, labels, np.stack(cols, axis=1), rate,
              description=f"KneeMKO {results.version} results: {results.name}")
    return path


def read_exported_kinematics(path):
    """Read back ``{model: U (F, 6)}`` from a file written by :func:`export_c3d`."""
    content = read_c3d(path)
    out = {}
    for j, lab in enumerate(content.labels):
        if lab.endswith(":KneeAngles"):
            code = lab.rsplit(":", 1)[0]
            k = content.labels.index(f"{code}:KneeDisplacements")
            out[code] = np.concatenate([content.points[:, j], content.points[:, k]], 1) * 1e3
    return out
