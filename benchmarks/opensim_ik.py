"""KneeMKO's solve() against OpenSim's inverse kinematics, side by side in one run (issue 12).

The problem is the one ``kneemko bench`` times (solver/bench.py, ``bench_model``): the
synthetic trial of the spherical or the hinge model (1000 frames, 2 mm marker noise,
seed 3). The script writes an equivalent OpenSim model (.osim): the thigh a free body
(FreeJoint to ground), the shank on a BallJoint (spherical knee) or a PinJoint (hinge)
at the knee centre (thigh D = shank P) and, for the pin, about the thigh's w axis, as
the hinge model's two constant angles fix it; bodies are KneeMKO's segment frames
(origin P, X = u), markers at the same local positions with the same weights. The
markers go to a .trc file, read back by OpenSim's ``MarkersReference``.

OpenSim is timed as its InverseKinematicsTool runs: ``InverseKinematicsSolver``
assembled on the first frame, then ``track`` frame to frame (each frame starts from the
previous frame's solution), with an accuracy tight enough to reach KneeMKO's optimum;
``--cold`` also times assembling every frame from the model's default pose. KneeMKO's
``solve()`` is timed on the same frames (median of ``--repeats``), in the same process,
alternating with OpenSim, so the ratio holds on a busy machine. Printed per knee:
us/frame of each, the ratio, the marker RMS of both and the largest distance between
their model markers (the same optimum: both agree to a fraction of a micrometre).

OpenSim is never a KneeMKO dependency. To run this, give it a virtual environment of
its own (the ``opensim`` wheel on the package registry, Python 3.11 / Linux)::

    python3 -m venv /work/osim
    /work/osim/bin/pip install opensim numpy scipy
    /work/osim/bin/pip install -c constraints.txt -e .     # KneeMKO, for solve()
    /work/osim/bin/python benchmarks/opensim_ik.py [--frames N] [--repeats R]
        [--accuracy A] [--cold] [--keep DIR] [--json]

Without opensim it prints these instructions and exits 0.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

INSTALL = ("opensim is not installed in this Python ({exe}). OpenSim is not a KneeMKO "
           "dependency; to run this comparison give it a virtual environment of its own:\n"
           "    python3 -m venv /work/osim\n"
           "    /work/osim/bin/pip install opensim numpy scipy\n"
           "    /work/osim/bin/pip install -c constraints.txt -e .\n"
           "    /work/osim/bin/python benchmarks/opensim_ik.py")
KNEES = ("spherical", "hinge")


def bench_trial_settings():
    """Frames, seed and noise of ``kneemko bench``'s synthetic trial (solver/bench.py)."""
    from solver import bench

    p = inspect.signature(bench.bench_model).parameters
    seed = p["seed"].default if "seed" in p else 3
    frames = p["n_frames"].default if "n_frames" in p else 1000
    return {"n_frames": frames, "seed": seed, "noise_mm": 2.0}


def body_fixed_xyz(R):
    """Body-fixed X-Y-Z Euler angles (OpenSim's frame orientation) of rotation ``R``."""
    b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    a = np.arctan2(-R[1, 2], R[2, 2])
    c = np.arctan2(-R[0, 1], R[0, 0])
    return np.array([a, b, c])


def _rot_xyz(angles):
    a, b, c = angles
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


def knee_geometry(trial, knee):
    """The OpenSim description of a KneeMKO trial's model, in its segment frames.

    Returns
    -------
    dict
        ``markers``: (name, body, local position) per marker; ``weights``; and the knee
        joint's frames: location and orientation (body-fixed XYZ) in the thigh and in the
        shank, such that the joint's coordinates are zero in the calibration pose and a
        pin turns about the thigh's w axis.
    """
    from solver.natural_coordinates import frame

    mb = trial.model
    thigh, shank = mb.kinematics.thigh, mb.kinematics.shank
    # Marker SCS coordinates: r_local = B n (n = B^-1 r_local, natural_coordinates).
    markers = []
    for name, seg, n in zip(mb.marker_names, mb.marker_segment, mb.marker_local):
        B = (thigh, shank)[seg].B()
        markers.append((name, ("thigh", "shank")[seg], B @ n))
    x = np.asarray(trial.x_calibration, dtype=float).reshape(24)
    Rt, Pt = frame(x[:12], thigh)
    Rs, Ps = frame(x[12:], shank)
    Dt = x[6:9]
    if np.linalg.norm(Dt - Ps) > 1e-9:
        raise ValueError("the calibration pose does not put thigh D on shank P")
    if knee == "hinge":
        z = x[9:12] / np.linalg.norm(x[9:12])  # the thigh's w: the hinge axis
        a = np.cross(z, Rt[:, 1])
        xa = a / np.linalg.norm(a)
        RJ = np.stack([xa, np.cross(z, xa), z], axis=1)
    else:
        RJ = Rt
    return {
        "markers": markers, "weights": np.asarray(mb.marker_weights, dtype=float),
        "in_thigh": (Rt.T @ (Dt - Pt), body_fixed_xyz(Rt.T @ RJ)),
        "in_shank": (np.zeros(3), body_fixed_xyz(Rs.T @ RJ)),
    }


def write_osim(osim, geometry, knee, path):
    """Build the OpenSim model of ``geometry`` and print it to ``path`` (.osim)."""
    V = osim.Vec3
    model = osim.Model()
    model.setName(f"kneemko_{knee}")
    thigh = osim.Body("thigh", 7.0, V(0, -0.2, 0), osim.Inertia(0.1, 0.02, 0.1))
    shank = osim.Body("shank", 3.5, V(0, -0.2, 0), osim.Inertia(0.05, 0.01, 0.05))
    model.addBody(thigh)
    model.addBody(shank)
    model.addJoint(osim.FreeJoint("ground_thigh", model.getGround(), V(0, 0, 0), V(0, 0, 0),
                                  thigh, V(0, 0, 0), V(0, 0, 0)))
    (lt, ot), (ls, os_) = geometry["in_thigh"], geometry["in_shank"]
    cls = osim.PinJoint if knee == "hinge" else osim.BallJoint
    model.addJoint(cls("knee", thigh, V(*lt), V(*ot), shank, V(*ls), V(*os_)))
    for name, body, r in geometry["markers"]:
        model.addMarker(osim.Marker(name, thigh if body == "thigh" else shank, V(*r)))
    model.finalizeConnections()
    model.printToXML(str(path))


def write_trc(osim, names, markers, rate, path):
    """Markers (F, m, 3) in metres to a .trc file."""
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels(list(names))
    for f in range(markers.shape[0]):
        row = osim.RowVectorVec3(len(names))
        for i in range(len(names)):
            row[i] = osim.Vec3(*markers[f, i])
        table.appendRow(f / rate, row)
    table.addTableMetaDataString("DataRate", str(rate))
    table.addTableMetaDataString("Units", "m")
    osim.TRCFileAdapter.write(table, str(path))


class OpenSimIK:
    """OpenSim's IK on a model and marker file, run as its InverseKinematicsTool runs."""

    def __init__(self, osim, osim_path, trc_path, names, weights, accuracy):
        self.osim = osim
        self.model = osim.Model(str(osim_path))
        self.state = self.model.initSystem()
        mw = osim.SetMarkerWeights()
        for n, w in zip(names, weights):
            mw.cloneAndAppend(osim.MarkerWeight(n, float(w)))
        self.mref = osim.MarkersReference(str(trc_path), mw)
        self.n_frames = self.mref.getNumFrames()
        rate = self.mref.getSamplingFrequency()
        self.times = [f / rate for f in range(self.n_frames)]
        self.ik = osim.InverseKinematicsSolver(self.model, self.mref,
                                               osim.SimTKArrayCoordinateReference(), np.inf)
        self.ik.setAccuracy(accuracy)
        self.names = names

    def _default_state(self):
        self.state = self.model.initializeState()

    def run(self, collect=False, cold=False):
        """Solve every frame; with ``collect`` return the model markers (F, m, 3)."""
        osim, ik = self.osim, self.ik
        self._default_state()
        s = self.state
        out = np.empty((self.n_frames, len(self.names), 3)) if collect else None
        order = None
        for f, t in enumerate(self.times):
            s.setTime(t)
            if f == 0 or cold:
                if cold:
                    self.model.setStateVariableValues(s, self._defaults)
                ik.assemble(s)
            else:
                ik.track(s)
            if collect:
                if order is None:
                    idx = {ik.getMarkerNameForIndex(i): i for i in range(len(self.names))}
                    order = [idx[n] for n in self.names]
                locs = osim.SimTKArrayVec3()
                ik.computeCurrentMarkerLocations(locs)
                out[f] = [[locs.getElt(i)[k] for k in range(3)] for i in order]
        return out

    def prepare_cold(self):
        self._default_state()
        self._defaults = self.model.getStateVariableValues(self.state)


def marker_rms(model_markers, measured):
    """Root mean square marker distance (m) over every frame and marker."""
    d = np.linalg.norm(model_markers - measured, axis=-1)
    return float(np.sqrt(np.nanmean(d**2)))


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def compare(osim, knee, folder, frames=None, repeats=5, accuracy=1e-9, cold=False):
    """Time OpenSim's IK and KneeMKO's solve() on one knee's bench trial; a dict of results."""
    from solver.solve import solve
    from solver.synthetic import make_trial

    settings = bench_trial_settings()
    if frames:
        settings["n_frames"] = frames
    trial = make_trial(knee, settings["n_frames"], seed=settings["seed"],
                       noise_mm=settings["noise_mm"])
    F = trial.markers.shape[0]
    geometry = knee_geometry(trial, knee)
    osim_path, trc_path = folder / f"kneemko_{knee}.osim", folder / f"kneemko_{knee}.trc"
    write_osim(osim, geometry, knee, osim_path)
    write_trc(osim, trial.model.marker_names, trial.markers, 100.0, trc_path)
    ik = OpenSimIK(osim, osim_path, trc_path, trial.model.marker_names, geometry["weights"],
                   accuracy)
    mb, joint = trial.model, trial.joint
    solve(mb, joint, trial.markers[:8])  # imports and caches warm, as the bench does
    res = {}

    def kneemko():
        res["x"] = solve(mb, joint, trial.markers)

    t_k, t_o = [], []
    for _ in range(repeats):  # alternated: both see the same machine load
        t_k.append(_median_time(kneemko, 1))
        t_o.append(_median_time(ik.run, 1))
    r = res["x"]
    k_markers = mb.markers_from_x(r.x)
    o_markers = ik.run(collect=True)
    out = {
        "knee": knee, "frames": F, "opensim_accuracy": accuracy,
        "kneemko_us_per_frame": float(np.median(t_k)) / F * 1e6,
        "opensim_us_per_frame": float(np.median(t_o)) / F * 1e6,
        "kneemko_converged": int(np.sum(r.converged)),
        "kneemko_marker_rms_mm": marker_rms(k_markers, trial.markers) * 1e3,
        "opensim_marker_rms_mm": marker_rms(o_markers, trial.markers) * 1e3,
        "max_model_marker_distance_um": float(np.max(np.linalg.norm(k_markers - o_markers,
                                                                    axis=-1))) * 1e6,
    }
    out["ratio"] = out["opensim_us_per_frame"] / out["kneemko_us_per_frame"]
    if cold:
        ik.prepare_cold()
        out["opensim_cold_us_per_frame"] = _median_time(
            lambda: ik.run(cold=True), max(1, repeats // 2)) / F * 1e6
        out["cold_ratio"] = out["opensim_cold_us_per_frame"] / out["kneemko_us_per_frame"]
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=None, help="default: the bench's (1000)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--accuracy", type=float, default=1e-9, help="OpenSim IK accuracy")
    p.add_argument("--cold", action="store_true",
                   help="also time OpenSim assembling each frame from the default pose")
    p.add_argument("--keep", metavar="DIR", help="write the .osim and .trc files into DIR "
                   "(a new folder) instead of a temporary one")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        import opensim as osim
    except ImportError:
        print(INSTALL.format(exe=sys.executable))
        return 0
    osim.Logger.removeFileSink()  # OpenSim would write opensim.log into the current folder
    osim.Logger.setLevelString("warn")  # not a line per model loaded
    if args.keep:
        folder = Path(args.keep)
        if folder.exists():  # never write over what someone else put there
            print(f"opensim_ik: {folder} exists; --keep needs a new folder", file=sys.stderr)
            return 1
        folder.mkdir(parents=True)
        ctx = None
    else:
        ctx = tempfile.TemporaryDirectory(prefix="kneemko-opensim-")
        folder = Path(ctx.name)
    try:
        rows = [compare(osim, k, folder, args.frames, args.repeats, args.accuracy, args.cold)
                for k in KNEES]
    finally:
        if ctx is not None:
            ctx.cleanup()
    if args.json:
        print(json.dumps({"opensim": osim.__version__, "rows": rows}, indent=1))
        return 0
    print(f"OpenSim {osim.__version__} InverseKinematicsSolver (assemble, then track frame to "
          f"frame; accuracy {args.accuracy:g}) against KneeMKO solve(), same frames, "
          f"median of {args.repeats}")
    for r in rows:
        line = (f"{r['knee']:<10} {r['frames']} frames  KneeMKO {r['kneemko_us_per_frame']:7.1f}"
                f" us/frame  OpenSim {r['opensim_us_per_frame']:7.1f} us/frame  "
                f"x{r['ratio']:.2f}   marker RMS {r['kneemko_marker_rms_mm']:.6f} / "
                f"{r['opensim_marker_rms_mm']:.6f} mm, model markers within "
                f"{r['max_model_marker_distance_um']:.3f} um")
        if "cold_ratio" in r:
            line += (f"   OpenSim from the default pose {r['opensim_cold_us_per_frame']:.0f} "
                     f"us/frame (x{r['cold_ratio']:.1f})")
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
