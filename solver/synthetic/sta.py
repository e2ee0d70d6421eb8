"""Soft tissue artefact (STA) model driven by hip and knee angles (Bonci et al. 2014).

Bonci, Camomilla, Dumas, Cheze, Cappozzo (2014) J Biomech 47:2354 model the
displacement of each skin marker in its bone frame as a linear combination of the
hip's three angles and the knee flexion angle. The same group's modal description
of the artefact (Dumas et al. 2014, J Biomech 47; Camomilla et al. 2015, J Biomech
48) found the artefact of a marker cluster to be mostly a rigid motion of the whole
cluster, so the displacement of marker
``m`` of a segment here is

    d_m(t) = s_m [ a_r (T + [c - p_m]x Omega) + a_d D_m ] q(t)

- ``q = [hip flexion, hip adduction, hip internal rotation, knee flexion]`` (deg),
  zero in the static pose, so the static trial has no artefact;
- ``T`` (3x4) and ``Omega`` (3x4) are the segment's rigid translation and rotation
  modes (rotation about the cluster centroid ``c``, linearised), shared by its
  markers (the rotation's displacements about 0.4 of the translation's); ``D_m``
  (3x4) is the marker's own deformation term; every coefficient
  is drawn from a seeded normal distribution, per driver divided by the driver's
  typical amplitude so that no angle dominates by its units alone;
- ``a_r = 0.75``, ``a_d = 0.25`` set the rigid share; markers on a rigid plate
  (cluster marker sets) get no deformation term and their modes are applied as exact
  rigid motions (translation and rotation vector linear in ``q``);
- skin slides more than it compresses: the component along the marker's outward
  skin normal (approximated by the radial direction from the bone's long axis) is
  halved;
- ``s_m`` scales each marker so that its peak displacement over the trial equals a
  target: about 30 mm near the knee decreasing to 25 mm at mid-thigh on the thigh
  (distal thigh markers move most, e.g. Stagni et al. 2005, J Biomech 38), 14 to
  11 mm from the knee to the ankle on the shank, +-1 mm per marker. Bonci et al.
  fitted their coefficients per subject and task, so the peaks are set per trial.

Parts of the artefact (:meth:`STAModel.restricted`; the generator's ``sta_split``,
``sta_modes`` and ``sta_drivers``), to show one at a time:

- modes: the scaled displacements of each segment's markers are split as Dumas et al.
  2014 analysed measured STA, into the cluster's translation (the displacement of the
  markers' centroid, one vector shared by the segment's markers), its rotation about
  the centroid (the least-squares linearised rotation of the rest, ``omega x (p - c)``:
  the centroid stays put and inter-marker distances are kept to first order) and the
  deformation left over; the three add up to the full artefact. Rigid clusters have
  translation and rotation only, applied as exact rigid motions;
- drivers: "hip" (the three hip angles) and "knee" (knee flexion, the
  "knee-angle-driven" artefact: zero where flexion is at its static value, linear in
  flexion); a driver switched off contributes nothing;
- split: the thigh's share of the artefact, a balance in [0, 1]: the thigh keeps
  ``min(1, 2 split)`` of its artefact and the shank ``min(1, 2 (1 - split))``, so 0.5
  (the default) is the full artefact on both, 0 the shank's alone, 1 the thigh's alone.

The per-marker scales ``s_m`` are those of the full artefact: a part shown alone is
that part of the same artefact (not scaled up to the targets again), and with every
mode, both drivers and a split of 0.5 the model is the full one, bitwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

#: Typical amplitudes (deg) of the drivers: hip flexion, adduction, rotation, knee flexion.
DRIVER_SCALE = np.array([40.0, 10.0, 10.0, 60.0])
DRIVER_NAMES = ("hip flexion", "hip adduction", "hip internal rotation", "knee flexion")
RIGID_SHARE, DEFORMATION_SHARE = 0.75, 0.25
NORMAL_SHARE = 0.5  # factor on the displacement along the skin normal
ROTATION_SHARE = 0.4  # rotation mode's displacements relative to the translation mode's
#: The artefact's modes (Dumas et al. 2014), in this order everywhere.
STA_MODES = ("translation", "rotation", "deformation")
#: What drives it: the hip angles (driver columns 0-2) and knee flexion (column 3).
STA_DRIVERS = ("hip", "knee")
DRIVER_COLUMNS = {"hip": (0, 1, 2), "knee": (3,)}
#: The default thigh share (:func:`split_factors`): both segments' full artefact.
STA_SPLIT = 0.5


def split_factors(split):
    """Factors (thigh, shank) on each segment's artefact for a thigh share ``split``.

    Parameters
    ----------
    split : float
        In [0, 1]: 0 the shank's artefact only, 0.5 both in full, 1 the thigh's only.

    Returns
    -------
    (float, float)
    """
    split = float(split)
    return min(1.0, 2.0 * split), min(1.0, 2.0 * (1.0 - split))


def modal_parts(coefficients, local, segment):
    """Translation, rotation and deformation parts of each segment's STA coefficients.

    Parameters
    ----------
    coefficients : array (m, 3, 4)
        Displacement of each marker in its bone frame per unit of each driver.
    local : array (m, 3)
        Marker positions in their bone frames.
    segment : array (m,) of int

    Returns
    -------
    tuple of three arrays (m, 3, 4)
        Per segment: the centroid's displacement (shared by its markers), the
        least-squares linearised rotation about the centroid of what is left
        (``omega x (p_m - c)``) and the rest; they add up to ``coefficients``.
    """
    K = np.asarray(coefficients, float)
    local = np.asarray(local, float)
    segment = np.asarray(segment)
    trans, rot = np.zeros_like(K), np.zeros_like(K)
    for s in np.unique(segment):
        idx = np.flatnonzero(segment == s)
        t = K[idx].mean(axis=0)  # (3, 4)
        r = local[idx] - local[idx].mean(axis=0)
        A = -_skew(r)  # omega x r = -[r]x omega, (n, 3, 3)
        # One rotation per driver column fitted to all the segment's markers at once
        # (lstsq: collinear markers leave the rotation about their line free).
        omega = np.linalg.lstsq(A.reshape(-1, 3), (K[idx] - t).reshape(-1, 4), rcond=None)[0]
        trans[idx] = t
        rot[idx] = A @ omega
    return trans, rot, K - trans - rot


def _skew(r):
    """Matrices (..., 3, 3) with ``skew(r) @ a = r x a``."""
    z = np.zeros(r.shape[:-1])
    x, y, w = r[..., 0], r[..., 1], r[..., 2]
    return np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1).reshape(r.shape[:-1] + (3, 3))


def peak_targets_mm(local, segment, rng, scale=1.0):
    """Peak STA (mm) of each marker from its distance to the knee centre.

    Parameters
    ----------
    local : array (m, 3)
        Marker positions in their bone frame (m), knee centre at the origin.
    segment : array (m,) of int
        0 thigh, 1 shank.
    rng : numpy Generator
    scale : float
        Multiplies every target (``sta_scale``).

    Returns
    -------
    array (m,)
    """
    dist = np.linalg.norm(local, axis=1)
    thigh = 30.0 - 5.0 * np.clip((dist - 0.05) / 0.20, 0.0, 1.0)
    shank = 14.0 - 3.0 * np.clip((dist - 0.05) / 0.35, 0.0, 1.0)
    base = np.where(np.asarray(segment) == 0, thigh, shank)
    return scale * (base + rng.uniform(-1.0, 1.0, len(base)))


@dataclass
class STAModel:
    """Per-marker STA coefficients.

    Attributes
    ----------
    coefficients : array (m, 3, 4)
        Linear part: displacement in the bone frame (m) per degree of each driver.
    targets_mm : array (m,)
        Peak displacement each marker was scaled to.
    rigid : array (m,) of bool
        Markers of a rigid cluster: their artefact is the exact rigid motion of
        :attr:`modes` (translation and rotation vector linear in the drivers).
    modes : list of (indices, centre, T, Omega)
        Rigid modes of rigid clusters: marker indices, centroid (m), translation
        (m per degree) and rotation vector (rad per degree) coefficients (3, 4).
    """

    coefficients: np.ndarray
    targets_mm: np.ndarray
    rigid: np.ndarray
    modes: list = field(default_factory=list)

    def restricted(self, local, segment, modes=STA_MODES, drivers=STA_DRIVERS,
                   split=STA_SPLIT):
        """This artefact with only some of its parts (module docstring).

        Parameters
        ----------
        local : array (m, 3)
            Marker positions in their bone frames (m).
        segment : array (m,) of int
            0 thigh, 1 shank.
        modes : sequence of str
            Some of :data:`STA_MODES`.
        drivers : sequence of str
            Some of :data:`STA_DRIVERS`.
        split : float
            The thigh's share in [0, 1] (:func:`split_factors`).

        Returns
        -------
        STAModel
            ``self`` itself when every part is kept (bitwise the full artefact).
        """
        modes, drivers = set(modes), set(drivers)
        if modes >= set(STA_MODES) and drivers >= set(STA_DRIVERS) and split == STA_SPLIT:
            return self
        segment = np.asarray(segment)
        on = np.zeros(4)
        for d in drivers:
            on[list(DRIVER_COLUMNS[d])] = 1.0
        factor = np.where(segment == 0, *split_factors(split))  # (m,)
        K = self.coefficients
        if not modes >= set(STA_MODES):
            parts = modal_parts(K, local, segment)
            K = sum((p for name, p in zip(STA_MODES, parts) if name in modes),
                    np.zeros_like(K))
        K = K * on * factor[:, None, None]
        kept = [(idx, c, T * on * factor[idx[0]] * ("translation" in modes),
                 Om * on * factor[idx[0]] * ("rotation" in modes))
                for idx, c, T, Om in self.modes]
        return STAModel(K, self.targets_mm * factor, self.rigid.copy(), kept)

    def displacement(self, drivers, local=None):
        """STA displacements (F, m, 3) in metres, bone frames, for drivers (F, 4) in deg.

        ``local`` (m, 3), the marker positions in their bone frames, is needed when
        the model has rigid-cluster modes.
        """
        q = np.asarray(drivers, float)
        d = np.einsum("mij,fj->fmi", self.coefficients, q)
        for idx, c, T, Om in self.modes:
            r = np.asarray(local, float)[idx] - c
            R = Rotation.from_rotvec(q @ Om.T).as_matrix()  # (F, 3, 3)
            d[:, idx] += (q @ T.T)[:, None, :] + np.einsum("fij,mj->fmi", R, r) - r
        return d


def make_sta_model(local, segment, drivers, rng, targets_mm, rigid_clusters=False):
    """Draw the coefficients and scale each marker to its target peak over ``drivers``.

    Parameters
    ----------
    local : array (m, 3)
        Marker positions in their bone frames (m).
    segment : array (m,) of int
        0 thigh, 1 shank.
    drivers : array (F, 4)
        The trial's drivers (deg) at the marker time stamps.
    rng : numpy Generator
    targets_mm : array (m,)
        Peak displacement of each marker (mm); for rigid clusters the segment's
        markers share one scale, set so that their mean peak (of the linearised
        motion) is the mean target.
    rigid_clusters : bool
        Markers on rigid plates: rigid modes only, applied as exact rigid motions.

    Returns
    -------
    STAModel
    """
    local = np.asarray(local, float)
    segment = np.asarray(segment)
    q = np.asarray(drivers, float) / DRIVER_SCALE  # drivers in units of their typical size
    K = np.zeros((len(local), 3, 4))
    raw_modes = []
    for s in (0, 1):
        idx = np.flatnonzero(segment == s)
        if not idx.size:
            continue
        c = local[idx].mean(axis=0)
        r = local[idx] - c
        rho = max(float(np.sqrt(np.mean(np.sum(r**2, 1)))), 1e-3)
        T = rng.normal(size=(3, 4))
        # Rotation (rad) whose displacements are ROTATION_SHARE of the translation's.
        Om = ROTATION_SHARE * rng.normal(size=(3, 4)) / rho
        G = T[None] - _skew(r) @ Om[None]  # omega x r = -r x omega
        g = np.mean(np.linalg.norm(G, axis=(1, 2)))  # one factor: the modes stay rigid
        G, T, Om = G / g, T / g, Om / g
        raw_modes.append((idx, c, T, Om))
        D = rng.normal(size=(len(idx), 3, 4))
        D /= np.linalg.norm(D, axis=(1, 2), keepdims=True)
        K[idx] = G if rigid_clusters else RIGID_SHARE * G + DEFORMATION_SHARE * D
    if not rigid_clusters:
        radial = local * np.array([1.0, 0.0, 1.0])
        n = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
        P = np.eye(3) - (1.0 - NORMAL_SHARE) * n[:, :, None] * n[:, None, :]
        K = P @ K
    raw = np.einsum("mij,fj->fmi", K, q)
    peak = np.linalg.norm(raw, axis=2).max(axis=0) if len(q) else np.zeros(len(local))
    targets = np.asarray(targets_mm, float) / 1000.0
    rigid = np.full(len(local), bool(rigid_clusters))
    if rigid_clusters:
        # One scale per rigid plate, applied to the mode parameters: the plate moves rigidly.
        modes = []
        for idx, c, T, Om in raw_modes:
            mean_peak = peak[idx].mean()
            k = targets[idx].mean() / mean_peak if mean_peak > 1e-12 else 0.0
            modes.append((idx, c, k * T / DRIVER_SCALE, k * Om / DRIVER_SCALE))
        return STAModel(np.zeros_like(K), np.asarray(targets_mm, float), rigid, modes)
    scale = np.where(peak > 1e-12, targets / np.maximum(peak, 1e-300), 0.0)  # no motion, none
    coefficients = K * scale[:, None, None] / DRIVER_SCALE
    return STAModel(coefficients, np.asarray(targets_mm, float), rigid)
