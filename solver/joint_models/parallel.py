"""Parallel mechanism knee (Duprey 2010 / R2016; R2017 soft variant; geometry Gasparutto 2015).

Two sphere-on-plane contacts ``(r_centre,femur - r_contact,tibia) . n_tibia - R = 0``
and ligaments ``|r_lig,femur - r_lig,tibia|``. Femur points are given in the
femur frame (origin thigh D, axes of B'), tibia points in the tibia frame (origin
shank P, aligned axes), as in the generic geometry of METHOD Section 5. Radii and
lengths are measured on that geometry in one pose, so the mechanism assembles exactly
there.

Which pose (METHOD Section 10, revised): "mean" measures them on the pose with the
calibration poses' mean kinematics (the trial-mean pose on ISB trials); from a flexed
pose the mechanism may then not extend to the trial's extended frames. "range" (the
default) keeps that pose if its assembly path spans the motion's whole flexion range
(checked by continuation); otherwise, given the motion's poses, it measures them on the
motion pose near the calibration pose in flexion whose path spans the range and passes
closest to the calibration pose (if none spans it, the one covering most of it). Without
motion poses it is the "mean" calibration. A noise-free mechanism is recovered exactly:
its motion poses all lie on it, so any of them gives its constants.

The candidates' paths are solved together (:func:`assembly_paths`), and "parallel" and
"parallel_soft" share one calibration (same geometry, same five rows; kept by a digest
of its inputs): the model records the pose used (``calibration_U``, deg and mm) and the
path's range (``flexion_range``, extension angles), the same for both. For the soft
model the range is that of its constants' rigid-ligament path (the solver's start); the
soft model itself solves any flexion at which its two contacts close.

Chosen by measurement on the five shared ISB trials (benchmarks/isb_models.py; issue
10). Where "mean" already spans (CSUOHIO_running, NTU_walking, OTTAWA_walking) both
give the same results. On NTU_kneeFlex and NTU_stepUp "range" assembles every frame
(hard model: 111/120 and 66/136 with "mean") but, on the frames "mean" assembled, it
trades accuracy between DoFs. Hard model: RMSE EF 4.5 -> 4.7, IER 4.6 -> 5.9 deg on
kneeFlex; EF 4.4 -> 6.0 deg but IER 10.6 -> 3.0 deg, AP 11.2 -> 7.9 mm on stepUp. Soft
model (every frame with "mean" too): kneeFlex AA 2.1 -> 2.3 deg, LM 1.9 -> 2.6 mm;
stepUp EF 5.8 -> 6.0, IER 3.4 -> 4.0 deg, the other DoFs better. Nothing tried is no
worse in every DoF of the hard model there (worst DoF's increase, deg or mm, kneeFlex /
stepUp): the best motion pose scored against the reference (an oracle: +0.5 / +1.5),
one or two trial-mean constants changed by up to 3 mm (+1.4 / +1.1 at best), 600
random changes of all five by up to 1.5 mm (+1.2 / +1.7), constants fitted to the
motion (+0.8 / +8.7), other choices among the candidates (path closest to the motion
over the whole trial or to the trial-mean path, lowest marker residual: about the
same), an isotropic scale (within 0.8-1.3 none spans stepUp). Keeping the trial-mean
pose for the soft model would leave its results unchanged but it is not exact on a
noise-free mechanism whose trial-mean pose is off the mechanism. Candidates from a
marker-only solve (model None) instead of the reference are not as good (stepUp hard
model EF 11.9 deg, AP 18.0 mm), so the reference poses are used where there are some.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field

import numpy as np

from .. import jit
from ..resources import load_json
from .base import FREE, IMPOSED, PENALISED, RDT, RPS, KneeModel, Rows, unit

LIGAMENTS = ("ACL", "PCL", "MCL", "LCL")
CALIBRATIONS = ("range", "mean")
#: Margin (deg) by which the path must extend past the motion's flexion range: marker
#: noise moves solutions a little past the reference's extremes.
RANGE_MARGIN = 5.0
#: At most this many motion poses are tried (one per 2 deg of flexion, nearest first).
MAX_CANDIDATES = 20
#: The last calibrations (pose used, path table) by their inputs: "parallel" and
#: "parallel_soft" share one (same geometry, same five rows), so a study makes it once.
_SHARED: dict = {}
_SHARED_MAX = 8
_SHARED_LOCK = threading.Lock()  # the GUI calibrates models in worker threads


#: A pose whose natural coordinates fingerprint the kinematics (segments, side, alignment).
_PROBE_U = np.array([[-31.0, 3.0, 7.0, 1.0, -2.0, 3.0]])


def _digest(*parts):
    """A key for numbers and arrays (shape and bytes of each)."""
    h = hashlib.blake2b(digest_size=16)
    for a in parts:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(repr(a.shape).encode() + a.tobytes())
    return h.digest()


@dataclass
class KneeGeometry:
    """Points (m) of the mechanism in the femur and tibia frames, for one knee side."""

    femur: dict
    tibia: dict
    normals: dict

    @classmethod
    def generic(cls, side="right", scale=1.0):
        """The generic adult geometry, scaled isotropically and mirrored (z) for a left knee."""
        d = load_json("presets", "knee_geometry_gasparutto2015.json")
        mirror = np.array([1.0, 1.0, -1.0 if side == "left" else 1.0])
        femur = {k: scale * mirror * np.array(v) for k, v in d["femur"].items()}
        tib = d["tibia"]
        tibia = {k: scale * mirror * np.array(v) for k, v in tib.items() if "normal" not in k}
        normals = {}
        for k in ("medial", "lateral"):
            n = mirror * np.array(tib[f"{k}_plane_normal"])
            normals[k] = n / np.linalg.norm(n)
        return cls(femur, tibia, normals)


def _femur_point(kin, p):
    """8-vector of a point given in the femur frame: r = rD_t + sum_i p_i f_i."""
    return unit(RDT) + p @ kin.linear_map[0:3]


def _tibia_point(kin, p):
    return unit(RPS) + p @ kin.linear_map[3:6]


def _tibia_direction(kin, n):
    return n @ kin.linear_map[3:6]


def _contact_vectors(kin, g):
    out = []
    for side in ("medial", "lateral"):
        a = _femur_point(kin, g.femur[f"{side}_condyle_centre"]) - _tibia_point(
            kin, g.tibia[f"{side}_contact"])
        out.append((a, _tibia_direction(kin, g.normals[side])))
    return out


def _ligament_vectors(kin, g, names):
    return [_femur_point(kin, g.femur[k]) - _tibia_point(kin, g.tibia[k]) for k in names]


def assembly_path(kin, rows, U_cal, lo=-160.0, hi=40.0, step=1.0):
    """The mechanism's one-DoF path: secondary DoFs as functions of theta1 (deg).

    Solved by continuation from the calibration pose outwards (blocks of 10 deg, each
    started from the previous block's end) so that the branch the mechanism was
    assembled on is followed; the generic geometry has a second branch nearby.

    Returns
    -------
    table : array (n, 6)
        Rows [theta1, AA, IER, LM, AP, PD]; rows where the closure failed are dropped.
    """
    return assembly_paths(kin, rows.alpha, rows.delta, rows.target[None], rows.scale[None],
                          np.asarray(U_cal, float)[None], lo, hi, step)[0]


def assembly_paths(kin, alpha, delta, target, scale, U_start, lo=-160.0, hi=40.0, step=1.0,
                   block=10):
    """Assembly paths of several mechanisms sharing their points, solved together.

    The batched form of :func:`assembly_path`: mechanism ``c`` has the rows ``alpha``,
    ``delta`` (r, 8) with its own ``target[c]`` and ``scale[c]`` and is assembled at
    ``U_start[c]``. Both directions of every mechanism march in lockstep, one block of
    ``block`` steps at a time; inside a block each angle starts from the block's first
    pose (reliable on the branch) and is closed by Newton's method with a per-angle stop;
    a direction ends at the first angle that does not close.

    Parameters
    ----------
    kin : KneeKinematics
    alpha, delta : array (r, 8)
    target, scale : array (C, r)
    U_start : array (C, 6)
        Poses (deg, mm) on each mechanism.
    lo, hi : float
        Extension angles (deg) the paths may reach.

    Returns
    -------
    list of C arrays (n_c, 6)
        Rows [theta1, AA, IER, LM, AP, PD] sorted by theta1, one row per angle.
    """
    target, scale = np.atleast_2d(target), np.atleast_2d(scale)
    U_start = np.atleast_2d(np.asarray(U_start, float))
    C = len(target)
    lane_c = np.concatenate([np.arange(C), np.arange(C)])  # lane -> mechanism
    sign = np.repeat([1.0, -1.0], C)
    a = np.clip(U_start[:, 0], lo, hi)[lane_c]
    Us = U_start[lane_c].copy()
    alive = np.ones(2 * C, bool)
    out = [[] for _ in range(C)]
    k = np.arange(block + 1) * step
    fd = np.zeros((6, 6))
    fd[1:, 1:] = 1e-6 * np.eye(5)  # forward differences in the five secondary DoFs
    while alive.any():
        L = np.flatnonzero(alive)
        theta = np.clip(a[L, None] + sign[L, None] * k, lo, hi)
        U = np.repeat(Us[L, None], block + 1, axis=1)
        U[..., 0] = theta
        U, ok = _close(kin, alpha, delta, target[lane_c[L]][:, None],
                       scale[lane_c[L]][:, None], U, fd)
        for i, lane in enumerate(L):
            c = lane_c[lane]
            if not ok[i].all():
                out[c].append(U[i, :np.argmin(ok[i])])  # the part closed before the failure
                alive[lane] = False
                continue
            out[c].append(U[i])
            Us[lane], a[lane] = U[i, -1], theta[i, -1]
            alive[lane] = lo < a[lane] < hi
    tables = []
    for parts in out:
        t = np.concatenate(parts, axis=0) if parts else np.zeros((0, 6))
        t = t[np.argsort(t[:, 0], kind="stable")]
        _, keep = np.unique(t[:, 0], return_index=True)
        tables.append(t[keep])
    return tables


def _close(kin, alpha, delta, target, scale, U, fd, iterations=40):
    """Newton closure of the secondary DoFs of U (..., 6) at fixed theta1 (vectorised).

    Returns the closed poses and whether each closed (scaled residuals below 1e-9)."""
    def residual(V):
        X = kin.pose_at(V).reshape(V.shape[:-1] + (8, 3))
        return (np.sum((alpha @ X) * (delta @ X), -1) - target) / scale

    U = U.copy()
    shape = U.shape[:-1]
    active = np.ones(shape, bool)
    for _ in range(iterations):
        idx = np.nonzero(active)
        V = U[idx]
        tg, sc = np.broadcast_to(target, shape + target.shape[-1:])[idx], \
            np.broadcast_to(scale, shape + scale.shape[-1:])[idx]
        X = kin.pose_at(V[None] + fd[:, None]).reshape(6, len(V), 8, 3)  # one call
        f = (np.sum((alpha @ X) * (delta @ X), -1) - tg) / sc  # (6, n, r)
        J = np.moveaxis((f[1:] - f[0]) / 1e-6, 0, -1)  # (n, r, 5)
        with np.errstate(all="ignore"):
            try:
                d = np.linalg.solve(J, -f[0][..., None])[..., 0]
            except np.linalg.LinAlgError:  # a singular angle: least squares for all
                d = (np.linalg.pinv(J) @ -f[0][..., None])[..., 0]
        d = np.where(np.isfinite(d), d, 0.0)
        V[:, 1:] += np.clip(d, -2.0, 2.0)
        U[idx] = V
        active[idx] = np.max(np.abs(d), axis=-1) >= 1e-10
        if not active.any():
            break
    return U, np.all(np.abs(residual(U)) < 1e-9, axis=-1)


def _constants(kin, g, U):
    """Radii (C, 2: medial, lateral) and ligament lengths (C, 4: LIGAMENTS order), in m,
    measured at the rigid poses of kinematics U (C, 6)."""
    X = kin.pose_at(np.atleast_2d(U)).reshape(-1, 8, 3)
    radii = np.stack([np.sum((a @ X) * (d @ X), -1) for a, d in _contact_vectors(kin, g)], -1)
    A = np.array(_ligament_vectors(kin, g, LIGAMENTS))
    return radii, np.linalg.norm(np.einsum("ka,cad->ckd", A, X), axis=-1)


def _five_targets(radii, lengths):
    """Targets and scales (C, 5) of the R2016 rows (contacts, ACL, PCL, MCL)."""
    lig = lengths[:, :3]
    return (np.concatenate([radii, lig**2], axis=1),
            np.concatenate([np.ones_like(radii), 2.0 * lig], axis=1))


@dataclass
class ParallelMechanism(KneeModel):
    """Model P of R2016: two hard contacts and three ligaments of constant length (1 DoF).

    Parameters
    ----------
    scale : float
        Isotropic scale of the generic geometry (1 = generic adult knee).
    radii, lengths : dict or None
        Measured in the calibration pose by :meth:`calibrate`.
    calibration : {"range", "mean"}
        Which pose they are measured on (module docstring); "mean" is the trial-mean
        calibration of earlier versions.
    poses : array (n, 24) or None
        The motion's poses (e.g. the trial's reference poses) for the "range" calibration.
    """

    scale: float = 1.0
    radii: dict | None = None
    lengths: dict | None = None
    geometry: KneeGeometry | None = field(default=None, repr=False)
    path_table: np.ndarray | None = field(default=None, repr=False)
    calibration: str = "range"
    poses: np.ndarray | None = field(default=None, repr=False)
    calibration_U: np.ndarray | None = field(default=None, repr=False)

    code = "parallel"
    label = "Parallel mechanism (R2016)"
    dof_status = (FREE, IMPOSED, IMPOSED, IMPOSED, IMPOSED, IMPOSED)
    relative_dofs = 1
    source = ("Duprey, Cheze, Dumas 2010 (J Biomech 43:2858); R2016; geometry Gasparutto "
              "et al. 2015 (J Biomech 48:1141).")
    hard_ligaments = ("ACL", "PCL", "MCL")
    # The generic mechanism has a second assembly branch about 15 deg of internal
    # rotation away; long first steps from a marker-based start can jump to it.
    trust_radius = 0.02

    def _geometry(self, kin):
        return self.geometry or KneeGeometry.generic(kin.side, self.scale)

    def __post_init__(self):
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"parallel calibration {self.calibration!r}; expected one of "
                             f"{', '.join(CALIBRATIONS)}")

    def calibrate(self, kinematics, x_calibration):
        """Measure radii and ligament lengths on ONE pose (see the module docstring).

        Averaging lengths over several poses would give a mechanism that assembles in
        none of them, and a single noisy frame can leave it a short assembly path; given
        several calibration poses, the (rigid) pose with their mean kinematics U is used.
        In the "range" calibration with motion poses (``poses``), that pose is kept if its
        assembly path spans the motion's flexion range, else a motion pose whose path
        does is used (:meth:`_spanning_pose`). The pose and its path are kept for the
        next calibration with the same inputs (the other parallel model of a study).

        Parameters
        ----------
        kinematics : KneeKinematics
        x_calibration : array (n, 24)
            The study's calibration pose(s).

        Returns
        -------
        ParallelMechanism
            Calibrated copy; ``calibration_U`` is the U (deg, mm) of the pose used.

        Raises
        ------
        ValueError
            If the mechanism cannot be assembled around that pose.
        """
        g = self._geometry(kinematics)
        x_cal = np.atleast_2d(np.asarray(x_calibration, float))
        x_cal = x_cal[np.all(np.isfinite(x_cal), axis=1)]
        if len(x_cal) == 0:
            raise ValueError(f"{self.label}: no finite calibration pose")
        # A rigid pose with the poses' mean kinematics. Static poses built from noisy
        # landmarks are not exactly rigid for the calibrated segment parameters, and a
        # mechanism measured on a sheared femur frame does not assemble on rigid ones.
        U_cal = kinematics.U(x_cal).mean(axis=0)
        span = self.calibration == "range" and self.poses is not None
        key = _digest(U_cal, self.poses if span else np.zeros(0), kinematics.linear_map,
                      kinematics.pose_at(_PROBE_U), RANGE_MARGIN, MAX_CANDIDATES,
                      *(v for part in (g.femur, g.tibia, g.normals)
                        for _, v in sorted(part.items())))
        with _SHARED_LOCK:
            shared = _SHARED.get(key)
        if shared is None:
            U_use = self._spanning_pose(kinematics, g, U_cal) if span else U_cal
            shared = (U_use, assembly_path(kinematics, self._measured(kinematics, g, U_use)
                                           ._five_rows(kinematics), U_use))
            with _SHARED_LOCK:
                while len(_SHARED) >= _SHARED_MAX:
                    _SHARED.pop(next(iter(_SHARED)))  # the oldest
                _SHARED[key] = shared
        U_cal, table = shared
        out = self._measured(kinematics, g, U_cal)
        out.path_table = table.copy()
        if len(out.path_table) < 2:
            raise ValueError(f"{self.label}: the mechanism cannot be assembled around the "
                             f"calibration pose (flexion {-U_cal[0]:.1f} deg)")
        return out

    def _measured(self, kin, g, U):
        """A copy with radii and lengths measured at the rigid pose of kinematics U."""
        radii, lengths = _constants(kin, g, np.asarray(U, float)[None])
        return type(self)(**{**self.__dict__,
                             "radii": dict(zip(("medial", "lateral"), map(float, radii[0]))),
                             "lengths": dict(zip(LIGAMENTS, map(float, lengths[0]))),
                             "geometry": g, "path_table": None,
                             "calibration_U": np.array(U, float)})

    def _spanning_pose(self, kin, g, U_cal):
        """U of the pose whose assembly path spans the motion's flexion range.

        ``U_cal`` itself is kept when its path spans the range (plus a margin). Otherwise
        the candidates are the motion's poses, one per 2 deg of flexion, the nearest
        ``MAX_CANDIDATES`` in flexion to ``U_cal``; among those whose path spans the
        range, the one whose path passes closest to ``U_cal`` (secondary DoFs at its
        flexion, deg and mm) is taken: the spanning mechanism most like the one ``U_cal``
        gives. If none spans it, the one covering most of it. The candidates' paths are
        solved together (:func:`assembly_paths`).
        """
        x = np.atleast_2d(np.asarray(self.poses, float))
        U = kin.U(x[np.all(np.isfinite(x), axis=1)])
        U = U[np.all(np.isfinite(U), axis=1)]
        if len(U) == 0:
            return U_cal
        lo, hi = U[:, 0].min() - RANGE_MARGIN, U[:, 0].max() + RANGE_MARGIN
        rows = self._measured(kin, g, U_cal)._five_rows(kin)
        if self._spans(assembly_path(kin, rows, U_cal, lo=lo, hi=hi), lo, hi):
            return U_cal
        order = np.argsort(np.abs(U[:, 0] - U_cal[0]), kind="stable")
        _, first = np.unique(np.floor(U[order, 0] / 2.0), return_index=True)
        cands = U[order[np.sort(first)][:MAX_CANDIDATES]]  # one per bin, nearest bins first
        target, scale = _five_targets(*_constants(kin, g, cands))
        best, best_key = U_cal, (np.inf, np.inf)
        for U_c, t in zip(cands, assembly_paths(kin, rows.alpha, rows.delta, target, scale,
                                                cands, lo, hi)):
            if len(t) < 2:
                continue
            if self._spans(t, lo, hi):
                at = np.array([np.interp(U_cal[0], t[:, 0], t[:, k]) for k in range(1, 6)])
                key = (0.0, float(np.linalg.norm(at - U_cal[1:])))
            else:
                key = (1.0, -(min(t[-1, 0], hi) - max(t[0, 0], lo)))  # more covered first
            if key < best_key:
                best, best_key = U_c, key
        return best

    @staticmethod
    def _spans(t, lo, hi):
        """Whether a path table reaches both ends of [lo, hi] (its grid is 1 deg)."""
        return len(t) >= 2 and t[0, 0] <= lo + 0.5 and t[-1, 0] >= hi - 0.5

    @property
    def flexion_range(self):
        """Extension angles theta1 (deg) over which the calibrated mechanism assembles."""
        return float(self.path_table[0, 0]), float(self.path_table[-1, 0])

    def _five_rows(self, kin):
        """The five hard rows of the R2016 mechanism (two contacts, ACL, PCL, MCL)."""
        return ParallelMechanism.bilinear_rows(self, kin)

    def path(self, theta1):
        """Secondary DoFs (..., 5) of the assembled mechanism at extension angles theta1 (deg),
        interpolated in the table computed at calibration (used as the solver's start)."""
        t = self.path_table
        th = np.asarray(theta1, float)
        return np.stack([np.interp(th, t[:, 0], t[:, k]) for k in range(1, 6)], axis=-1)

    def start_kinematics(self, U):
        """The marker start's flexion on the calibrated assembly path (:meth:`path`): a
        start on the calibrated branch keeps Newton there (the marker start converges on
        other solutions, 16-34 deg or mm away, on the shared ISB trials). None before
        calibration."""
        if self.path_table is None:
            return None
        out = np.array(U, float)
        out[:, 1:] = self.path(out[:, 0])
        return out

    def _check(self):
        if self.radii is None or self.lengths is None:
            raise ValueError(f"the {self.label} model must be calibrated before solving")

    def _contact_rows(self, kin):
        g = self._geometry(kin)
        cv = _contact_vectors(kin, g)
        return ([a for a, _ in cv], [d for _, d in cv],
                [self.radii["medial"], self.radii["lateral"]], [1.0, 1.0],
                ["medial contact", "lateral contact"])

    def bilinear_rows(self, kinematics):
        self._check()
        A, D, t, s, names = self._contact_rows(kinematics)
        g = self._geometry(kinematics)
        for k, a in zip(self.hard_ligaments,
                        _ligament_vectors(kinematics, g, self.hard_ligaments)):
            A.append(a)
            D.append(a)
            t.append(self.lengths[k] ** 2)
            s.append(2.0 * self.lengths[k])
            names.append(k)
        return Rows(np.array(A), np.array(D), np.array(t), np.array(s), tuple(names))

    def ligament_lengths(self, kinematics, x):
        """Lengths (m) of the four ligaments at poses x (..., 24) -> (..., 4)."""
        g = self._geometry(kinematics)
        X = np.asarray(x).reshape(np.shape(x)[:-1] + (8, 3))
        A = np.array(_ligament_vectors(kinematics, g, LIGAMENTS))
        return np.linalg.norm(np.einsum("ka,...ad->...kd", A, X), axis=-1)

    def scene_geometry(self, kinematics):
        """Points for drawing the mechanism: femur/tibia points in their frames (m)."""
        g = self._geometry(kinematics)
        return {"femur": g.femur, "tibia": g.tibia, "normals": g.normals,
                "radii": self.radii, "lengths": self.lengths}


@dataclass
class ParallelMechanismSoft(ParallelMechanism):
    """R2017's parallel model: two hard contacts, ligament length variations as a soft term.

    ``1/2 sum_k w_k (l_k - l_k0)^2`` with lengths in metres and weights 1e3, 1e4, 1e2, 1
    (ACL, PCL, MCL, LCL), as in the Gasparutto code.
    """

    weights: dict = field(default_factory=lambda: dict(
        load_json("presets", "knee_geometry_gasparutto2015.json")["ligament_weights_R2017"]))

    code = "parallel_soft"
    label = "Parallel mechanism (R2017, soft ligaments)"
    dof_status = (FREE, PENALISED, PENALISED, PENALISED, PENALISED, PENALISED)
    relative_dofs = 1
    source = "R2017; Gasparutto et al. 2015 (J Biomech 48:1141)."
    n_soft = 4

    def bilinear_rows(self, kinematics):
        self._check()
        A, D, t, s, names = self._contact_rows(kinematics)
        return Rows(np.array(A), np.array(D), np.array(t), np.array(s), tuple(names))

    def soft_rows(self, kinematics, x, run, U=None, J=None):
        self._check()
        g = self._geometry(kinematics)
        names = [k for k in LIGAMENTS if self.weights.get(k, 0.0) > 0.0]
        if not names:
            return None
        A = np.array(_ligament_vectors(kinematics, g, names))  # (r, 8)
        l0 = np.array([self.lengths[k] for k in names])
        e, Jac = np.empty((x.shape[0], len(names))), np.empty((x.shape[0], len(names), 24))
        if not jit.run("joint_models.ligaments_numba", "ligament_rows_frames",
                       np.ascontiguousarray(x), A, l0, e, Jac):
            X = x.reshape(x.shape[:-1] + (8, 3))
            d = np.einsum("ka,pad->pkd", A, X)
            l = np.linalg.norm(d, axis=-1)
            e = l - l0
            Jac = (A[None, :, :, None] * (d / l[..., None])[:, :, None, :]).reshape(
                x.shape[0], len(names), 24)
        wk = np.array([self.weights[k] for k in names])
        Winv = np.diag(1.0 / wk)
        energy = 0.5 * (e**2) @ wk
        return e, Jac, np.broadcast_to(Winv, (x.shape[0],) + Winv.shape), energy

    def start_kinematics(self, U):
        """The assembly path's start (:meth:`ParallelMechanism.start_kinematics`) with the
        marker start's internal rotation.

        With soft ligaments the solution leaves the rigid-ligament path, most in internal
        rotation (NTU_kneeFlex, low flexion: -5 deg against the path's -17), which the
        markers see; a turn about the tibial axis, normal to the plateaus, keeps the
        contacts closed. Measured (mean iterations, the path's start -> this one, with the
        solver's growing trust radius; same solutions): CSUOHIO_running 5.00 -> 4.30,
        NTU_kneeFlex 6.66 -> 5.53, NTU_walking 4.78 -> 3.62, OTTAWA_walking 5.33 -> 4.49,
        walk.c3d 4.16 -> 4.10, synthetic 3.31 -> 3.19; NTU_stepUp 5.13 -> 5.32 (its markers'
        rotation is further off). Keeping more of the marker start (AP, LM) was worse, and
        all of it converges on other solutions (16-34 deg or mm away).
        """
        out = ParallelMechanism.start_kinematics(self, U)
        if out is not None:
            out[:, 2] = np.asarray(U, float)[:, 2]
        return out

    def soft_curvature(self, kinematics, x, mu):
        """Kronecker part of the soft term's curvature, sum_k mu_k / l_k alpha_k alpha_k^T
        (P, 8, 8), with mu the soft multipliers w_k (l_k - l0_k). The rank-one part of the
        length's Hessian (along the ligament) is not Kronecker and is left out."""
        names = [k for k in LIGAMENTS if self.weights.get(k, 0.0) > 0.0]
        A = np.array(_ligament_vectors(kinematics, self._geometry(kinematics), names))
        out = np.empty((x.shape[0], 8, 8))
        if jit.run("joint_models.ligaments_numba", "ligament_curvature_frames",
                   np.ascontiguousarray(x), A, np.ascontiguousarray(mu, dtype=float), out):
            return out
        X = x.reshape(x.shape[:-1] + (8, 3))
        l = np.linalg.norm(np.einsum("ka,pad->pkd", A, X), axis=-1)
        return np.einsum("pk,ka,kb->pab", mu / l, A, A)

    @property
    def soft_count(self):
        return sum(1 for k in LIGAMENTS if self.weights.get(k, 0.0) > 0.0)
