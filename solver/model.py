"""The thigh-shank multi-body model: segments, markers and knee kinematics together.

This is what calibration produces and what the solver fits to each frame. The knee
joint model (solver.joint_models) is kept separate so the same multi-body model can
be solved with every joint model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .joint_models.base import Rows
from .kinematics import KneeKinematics
from .natural_coordinates import point_vector

THIGH, SHANK = 0, 1
SEGMENT_NAMES = ("thigh", "shank")


@dataclass
class MultibodyModel:
    """Thigh and shank in natural coordinates with their skin markers.

    Parameters
    ----------
    kinematics : KneeKinematics
        Segment parameters, knee side and JCS alignment.
    marker_names : sequence of str
    marker_segment : array (m,) of int
        0 for the thigh, 1 for the shank.
    marker_local : array (m, 3)
        Interpolation coefficients n of each marker in its segment
        (``r = rP + n1 u + n2 v + n3 w``).
    marker_weights : array (m,), optional
        Weights of the marker residuals (default 1).
    """

    kinematics: KneeKinematics
    marker_names: tuple
    marker_segment: np.ndarray
    marker_local: np.ndarray
    marker_weights: np.ndarray = field(default=None)

    def __post_init__(self):
        self.marker_names = tuple(self.marker_names)
        self.marker_segment = np.asarray(self.marker_segment, dtype=int)
        self.marker_local = np.asarray(self.marker_local, dtype=float).reshape(-1, 3)
        m = len(self.marker_names)
        if self.marker_weights is None:
            self.marker_weights = np.ones(m)
        self.marker_weights = np.asarray(self.marker_weights, dtype=float)
        for name, arr in (("marker_segment", self.marker_segment),
                          ("marker_local", self.marker_local),
                          ("marker_weights", self.marker_weights)):
            if len(arr) != m:
                raise ValueError(f"{name} has {len(arr)} entries for {m} markers")

    @property
    def segments(self):
        return (self.kinematics.thigh, self.kinematics.shank)

    def marker_vectors(self):
        """Interpolation 8-vectors (m, 8): marker = a . X over x = [Q_thigh, Q_shank]."""
        A = np.zeros((len(self.marker_names), 8))
        a = point_vector(self.marker_local)
        for s in (THIGH, SHANK):
            sel = self.marker_segment == s
            A[sel, 4 * s:4 * s + 4] = a[sel]
        return A

    def markers_from_x(self, x):
        """Model marker positions (..., m, 3) from x (..., 24)."""
        x = np.asarray(x, dtype=float)
        return np.einsum("ma,...ad->...md", self.marker_vectors(),
                         x.reshape(x.shape[:-1] + (8, 3)))

    def rigid_rows(self):
        """The 12 rigid-body constraints as bilinear rows (6 per segment, METHOD Section 2)."""
        A, D, t, s, names = [], [], [], [], []
        for seg, params in enumerate(self.segments):
            e = np.eye(8)[4 * seg:4 * seg + 4]
            u, v, w = e[0], e[1] - e[2], e[3]
            L = params.length
            pairs = ((u, u), (u, v), (u, w), (v, v), (v, w), (w, w))
            for (a, d), tgt, sc, nm in zip(pairs, params.rigid_targets(),
                                           (2.0, L, 1.0, 2.0 * L, L, 2.0),
                                           ("u.u", "u.v", "u.w", "v.v", "v.w", "w.w")):
                A.append(a)
                D.append(d)
                t.append(tgt)
                s.append(sc)
                names.append(f"{SEGMENT_NAMES[seg]} {nm}")
        return Rows(np.array(A), np.array(D), np.array(t), np.array(s), tuple(names))

    def segment_markers(self, segment):
        """Indices of the markers of one segment (0 thigh, 1 shank)."""
        return np.flatnonzero(self.marker_segment == segment)
