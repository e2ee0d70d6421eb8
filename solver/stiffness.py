"""The knee stiffness matrix S of the elastic model (METHOD Section 6).

S is a symmetric 6x6 matrix in U order [EF, AA, IER, LM, AP, PD]. The elastic model
only uses the reduced 5x5 block without EF, which must be symmetric positive
definite (SPD). Each coefficient carries its provenance: "published", "assumed"
(a project assumption, see the R2016 preset) or "user".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .resources import load_json
from .schema import short

PUBLISHED, ASSUMED, USER = "published", "assumed", "user"
#: Indices of U kept in the reduced matrix (EF removed).
REDUCED = slice(1, 6)


class StiffnessMatrixError(ValueError):
    """A stiffness matrix that cannot be used (not symmetric, reduced block not SPD, ...)."""


def _from_upper(rows, key="upper_triangle", provenance=False):
    """The symmetric 6x6 matrix of an upper triangle given row by row (U order)."""
    if not isinstance(rows, list) or len(rows) != 6:
        raise StiffnessMatrixError(f"\"{key}\" must be a list of 6 rows (the upper triangle "
                                   "in the order EF AA IER LM AP PD)")
    M = np.empty((6, 6), dtype=object if provenance else float)
    for i, row in enumerate(rows):
        if not isinstance(row, list) or len(row) != 6 - i:
            raise StiffnessMatrixError(f"\"{key}\" row {i + 1} must have {6 - i} values")
        for k, v in enumerate(row):
            if provenance and v not in (PUBLISHED, ASSUMED, USER):
                raise StiffnessMatrixError(
                    f"\"{key}\" row {i + 1}: unknown provenance {short(v)} (expected "
                    f"{PUBLISHED}, {ASSUMED} or {USER})")
            if not provenance and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise StiffnessMatrixError(f"\"{key}\" row {i + 1}: {short(v)} is not a number")
            M[i, i + k] = M[i + k, i] = v
    return M


@dataclass
class StiffnessMatrix:
    """A 6x6 stiffness matrix with per-coefficient provenance.

    Parameters
    ----------
    values : array (6, 6)
        Symmetric matrix.
    provenance : array (6, 6) of str
        "published", "assumed" or "user" for each coefficient (symmetric).
    name : str
    """

    values: np.ndarray
    provenance: np.ndarray = field(default=None)
    name: str = "user"

    def __post_init__(self):
        self.values = np.array(self.values, dtype=float)
        if self.values.shape != (6, 6):
            raise StiffnessMatrixError(f"stiffness matrix must be 6x6, got {self.values.shape}")
        if not np.all(np.isfinite(self.values)):
            raise StiffnessMatrixError("stiffness matrix has non-finite coefficients")
        if not np.allclose(self.values, self.values.T, rtol=1e-12, atol=1e-12):
            raise StiffnessMatrixError("stiffness matrix must be symmetric")
        if self.provenance is None:
            self.provenance = np.full((6, 6), USER, dtype=object)
        self.provenance = np.array(self.provenance, dtype=object)

    @classmethod
    def r2016(cls):
        """The R2016 preset (45 deg of flexion) with its three assumed coefficients."""
        return cls.from_preset("stiffness_R2016.json")

    @classmethod
    def from_preset(cls, filename):
        """Load a preset shipped in resources/presets."""
        return cls.from_dict(load_json("presets", filename), filename)

    @property
    def reduced(self):
        """The 5x5 block without EF, the only part the elastic model uses."""
        return self.values[REDUCED, REDUCED]

    def reduced_eigenvalues(self):
        """Eigenvalues of the reduced 5x5 block, ascending."""
        return np.linalg.eigvalsh(self.reduced)

    def is_spd(self):
        """Whether the reduced block is symmetric positive definite."""
        return bool(self.reduced_eigenvalues()[0] > 0.0)

    def check_spd(self):
        """Raise :class:`StiffnessMatrixError` with the reason if the reduced block is not SPD."""
        ev = self.reduced_eigenvalues()
        if ev[0] <= 0.0:
            raise StiffnessMatrixError(
                f"stiffness matrix '{self.name}': the reduced 5x5 block (EF removed) is not "
                f"positive definite (smallest eigenvalue {ev[0]:.4g}); the elastic model "
                "needs an SPD matrix. Edit the coefficients or use the nearest SPD matrix.")

    def with_value(self, i, j, value, provenance=USER):
        """A copy with S[i, j] = S[j, i] = value and that coefficient's provenance set."""
        V, P = self.values.copy(), self.provenance.copy()
        V[i, j] = V[j, i] = value
        P[i, j] = P[j, i] = provenance
        return StiffnessMatrix(V, P, self.name)

    def nearest_spd(self, min_eigenvalue=1e-6):
        """A copy whose reduced block is the nearest SPD matrix (eigenvalue clipping).

        For a symmetric matrix, clipping the eigenvalues is the Frobenius-nearest
        positive semi-definite matrix (Higham 1988); ``min_eigenvalue`` (relative to
        the largest eigenvalue) keeps it strictly definite. Changed coefficients get
        provenance "user"; the EF row and column are kept.
        """
        ev, vec = np.linalg.eigh(self.reduced)
        floor = min_eigenvalue * max(abs(ev[-1]), 1.0)
        if ev[0] >= floor:  # already SPD: nothing to change
            return StiffnessMatrix(self.values.copy(), self.provenance.copy(), self.name)
        R = (vec * np.maximum(ev, floor)) @ vec.T
        R = 0.5 * (R + R.T)
        V, P = self.values.copy(), self.provenance.copy()
        changed = ~np.isclose(R, V[REDUCED, REDUCED], rtol=1e-9,
                              atol=1e-12 * np.max(np.abs(V[REDUCED, REDUCED])))
        V[REDUCED, REDUCED] = R
        sub = P[REDUCED, REDUCED]
        sub[changed] = USER
        P[REDUCED, REDUCED] = sub
        return StiffnessMatrix(V, P, self.name + " (nearest SPD)")

    @classmethod
    def from_dict(cls, d, source=""):
        """Build from the preset layout (``upper_triangle``, optional
        ``provenance_upper_triangle``, ``name``); StiffnessMatrixError on bad input."""
        try:
            if not isinstance(d, dict) or "upper_triangle" not in d:
                raise StiffnessMatrixError('not a stiffness matrix file (no "upper_triangle")')
            values = _from_upper(d["upper_triangle"])
            prov = d.get("provenance_upper_triangle")
            if prov is not None:
                prov = _from_upper(prov, "provenance_upper_triangle", provenance=True)
            return cls(values, prov, str(d.get("name") or "imported"))
        except StiffnessMatrixError as err:
            raise StiffnessMatrixError(f"{source}: {err}" if source else str(err)) from None

    def to_dict(self):
        """Upper triangles of values and provenance (the preset layout)."""
        return {
            "name": self.name,
            "upper_triangle": [list(map(float, self.values[i, i:])) for i in range(6)],
            "provenance_upper_triangle": [list(self.provenance[i, i:]) for i in range(6)],
        }


def r2016_neutral_pose():
    """U0 of R2016 in the project convention (deg, deg, deg, mm, mm, mm)."""
    return np.array(load_json("presets", "stiffness_R2016.json")["U0"], dtype=float)


def r2016_weight():
    """The weight w of R2016 (1e-8)."""
    return float(load_json("presets", "stiffness_R2016.json")["w"])
