"""Parallel mechanism knee (Duprey 2010 / R2016; R2017 soft variant; geometry Gasparutto 2015).

Two sphere-on-plane contacts ``(r_centre,femur - r_contact,tibia) . n_tibia - R = 0``
and ligaments ``|r_lig,femur - r_lig,tibia|``. Femur points are given in the
femur frame (origin thigh D, axes of B'), tibia points in the tibia frame (origin
shank P, aligned axes), as in the generic geometry of METHOD Section 5. Radii and
lengths are measured on that geometry in the calibration pose, so the mechanism
assembles exactly there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..resources import load_json
from .base import FREE, IMPOSED, PENALISED, KneeModel, Rows, RDT, RPS, unit

LIGAMENTS = ("ACL", "PCL", "MCL", "LCL")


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


def _measure(alpha, delta, x_cal):
    X = np.atleast_2d(x_cal).reshape(-1, 8, 3)
    return float(np.mean(np.sum((alpha @ X) * (delta @ X), -1)))


@dataclass
class ParallelMechanism(KneeModel):
    """Model P of R2016: two hard contacts and three ligaments of constant length (1 DoF).

    Parameters
    ----------
    scale : float
        Isotropic scale of the generic geometry (1 = generic adult knee).
    radii, lengths : dict or None
        Measured in the calibration pose by :meth:`calibrate`.
    """

    scale: float = 1.0
    radii: dict | None = None
    lengths: dict | None = None
    geometry: KneeGeometry | None = field(default=None, repr=False)

    code = "parallel"
    label = "Parallel mechanism (R2016)"
    dof_status = (FREE, IMPOSED, IMPOSED, IMPOSED, IMPOSED, IMPOSED)
    relative_dofs = 1
    source = ("Duprey, Cheze, Dumas 2010 (J Biomech 43:2858); R2016; geometry Gasparutto "
              "et al. 2015 (J Biomech 48:1141).")
    hard_ligaments = ("ACL", "PCL", "MCL")

    def _geometry(self, kin):
        return self.geometry or KneeGeometry.generic(kin.side, self.scale)

    def calibrate(self, kinematics, x_calibration):
        g = self._geometry(kinematics)
        radii = {s: _measure(a, d, x_calibration)
                 for s, (a, d) in zip(("medial", "lateral"), _contact_vectors(kinematics, g))}
        lengths = {k: np.sqrt(_measure(a, a, x_calibration))
                   for k, a in zip(LIGAMENTS, _ligament_vectors(kinematics, g, LIGAMENTS))}
        return type(self)(**{**self.__dict__, "radii": radii, "lengths": lengths, "geometry": g})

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
        X = x.reshape(x.shape[:-1] + (8, 3))
        d = np.einsum("ka,pad->pkd", A, X)
        l = np.linalg.norm(d, axis=-1)
        e = l - np.array([self.lengths[k] for k in names])
        Jac = (A[None, :, :, None] * (d / l[..., None])[:, :, None, :]).reshape(
            x.shape[0], len(names), 24)
        Winv = np.diag(1.0 / np.array([self.weights[k] for k in names]))
        return e, Jac, np.broadcast_to(Winv, (x.shape[0],) + Winv.shape)

    @property
    def soft_count(self):
        return sum(1 for k in LIGAMENTS if self.weights.get(k, 0.0) > 0.0)
