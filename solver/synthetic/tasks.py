"""Task templates: one cycle of hip and knee motion per motor task.

Each template gives, as functions of the cycle phase (0 to 1, periodic), the knee
flexion angle and the three hip angles (flexion, adduction, internal rotation) in
degrees, plus the path of the hip centre (forward and vertical offsets in metres,
and what one cycle advances). Curves are drawn through key points taken from the
literature's mean curves with a shape-preserving (PCHIP) interpolant, so a curve's
extremes are its key points: no spline overshoot below full extension.

Key points are rounded readings of published mean curves, not fits:

- walking: Perry & Burnfield 2010 (Gait analysis), Winter 2009 (Biomechanics and
  motor control of human movement), Kadaba et al. 1990 (J Orthop Res 8:383);
- stair ascent: R2016's fluoroscopy trial range (about 0-70 deg), shapes after
  Protopapadaki et al. 2007 (Clin Biomech 22:203) and Riener et al. 2002 (Gait
  Posture 15:32), whose swing peak is larger than the range kept here;
- step-up: onto a 0.25 m step and back down, about 0-80 deg (the order of magnitude
  reported by step-up studies; no single source);
- hopping: repeated single-leg hops, Farley & Morgenroth 1999 (J Biomech 32:267),
  about 10-60 deg;
- cutting: side-step cut, Besier et al. 2001 (Med Sci Sports Exerc 33) and
  McLean et al. 2004 (Clin Biomech 19), about 10-60 deg;
- running: Novacheck 1998 (Gait Posture 7:77) at about 3.5 m/s, about 10-90 deg in
  stance and swing;
- sit-to-stand: Schenkman et al. 1990 (Phys Ther 70:638), Hughes et al. 1996
  (J Biomech 29:1509), about 0-95 deg.

Angles follow ISB clinical signs (flexion, adduction, internal rotation positive);
the generator applies the left-side mirroring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator


def periodic_curve(keys, phase):
    """Values of a periodic (period 1) shape-preserving curve through ``keys``.

    Parameters
    ----------
    keys : sequence of (phase, value)
        Phases in [0, 1), increasing.
    phase : array
        Any real phases (taken modulo 1).

    Returns
    -------
    array, shape of ``phase``
    """
    p = np.array([k[0] for k in keys], dtype=float)
    v = np.array([k[1] for k in keys], dtype=float)
    if len(p) == 1:
        return np.full(np.shape(phase), v[0])
    # Three tiled periods make the interpolant periodic in its middle one.
    pe = np.concatenate([p - 1.0, p, p + 1.0])
    ve = np.concatenate([v, v, v])
    return PchipInterpolator(pe, ve)(np.mod(phase, 1.0))


@dataclass(frozen=True)
class TaskTemplate:
    """One cycle of a motor task.

    Attributes
    ----------
    name : str
        Code used by :func:`solver.synthetic.generator.generate_trial`.
    label : str
    cycle_s : float
        Duration of one cycle (s).
    flexion, hip_flexion, hip_adduction, hip_rotation : tuple of (phase, deg)
        Key points of the knee flexion (flexion positive) and hip angles.
    forward, up : tuple of (phase, m)
        Periodic offsets of the hip centre (forward, vertical) from its standing
        position, for a subject of scale 1.
    advance : (float, float)
        Forward and upward progression of the hip centre per cycle (m, scale 1).
    yaw : tuple of (phase, deg)
        Heading of the pelvis about the vertical (positive to the left).
    literature_flexion : (float, float)
        The flexion range (deg) the literature reports for the task.
    events : tuple of (label, phase)
    source : str
    """

    name: str
    label: str
    cycle_s: float
    flexion: tuple
    hip_flexion: tuple
    hip_adduction: tuple
    hip_rotation: tuple
    forward: tuple = ((0.0, 0.0),)
    up: tuple = ((0.0, 0.0),)
    advance: tuple = (0.0, 0.0)
    yaw: tuple = ((0.0, 0.0),)
    literature_flexion: tuple = (0.0, 90.0)
    events: tuple = ()
    source: str = ""

    def angles(self, phase):
        """Knee flexion and hip angles at ``phase`` (cycles; any real number).

        Returns
        -------
        flexion : array (...,), deg, flexion positive
        hip : array (..., 3), deg: flexion, adduction, internal rotation
        """
        phase = np.asarray(phase, dtype=float)
        hip = np.stack([periodic_curve(self.hip_flexion, phase),
                        periodic_curve(self.hip_adduction, phase),
                        periodic_curve(self.hip_rotation, phase)], axis=-1)
        return periodic_curve(self.flexion, phase), hip

    def hip_path(self, phase):
        """Hip-centre offsets (forward, up) in m and pelvis heading (deg) at ``phase``."""
        phase = np.asarray(phase, dtype=float)
        fwd = periodic_curve(self.forward, phase) + self.advance[0] * phase
        up = periodic_curve(self.up, phase) + self.advance[1] * phase
        return fwd, up, periodic_curve(self.yaw, phase)

    @property
    def flexion_range(self):
        """(min, max) of the template's knee flexion (deg): its extreme key points."""
        v = [k[1] for k in self.flexion]
        return float(min(v)), float(max(v))


TASKS = {t.name: t for t in (
    TaskTemplate(
        "stair_ascent", "Stair ascent (step over step)", 1.4,
        flexion=((0.0, 58), (0.1, 62), (0.3, 35), (0.5, 10), (0.6, 4), (0.7, 25),
                 (0.85, 70), (0.94, 63)),
        hip_flexion=((0.0, 60), (0.3, 32), (0.6, 5), (0.8, 52), (0.9, 64)),
        hip_adduction=((0.0, 0), (0.2, 8), (0.5, 3), (0.72, -4), (0.9, -2)),
        hip_rotation=((0.0, 2), (0.3, 6), (0.6, -2), (0.85, -4)),
        up=((0.0, 0.0), (0.25, 0.02), (0.5, 0.0), (0.75, 0.02)),
        advance=(0.56, 0.34),  # two steps of 0.28 m tread and 0.17 m rise per cycle
        literature_flexion=(0.0, 70.0),
        events=(("Foot Strike", 0.0), ("Foot Off", 0.62)),
        source="R2016 (range); Protopapadaki et al. 2007; Riener et al. 2002"),
    TaskTemplate(
        "step_up", "Step-up onto a 0.25 m step and back down", 2.4,
        flexion=((0.0, 3), (0.12, 45), (0.25, 80), (0.42, 40), (0.55, 4), (0.65, 4),
                 (0.78, 60), (0.9, 25)),
        hip_flexion=((0.0, 2), (0.12, 45), (0.25, 70), (0.42, 35), (0.55, 3), (0.65, 3),
                     (0.78, 50), (0.9, 20)),
        hip_adduction=((0.0, 0), (0.25, 3), (0.5, 5), (0.8, 2)),
        hip_rotation=((0.0, 0), (0.3, 4), (0.6, -3), (0.85, 0)),
        forward=((0.0, 0.0), (0.3, 0.1), (0.55, 0.3), (0.65, 0.3), (0.9, 0.05)),
        up=((0.0, 0.0), (0.25, 0.02), (0.55, 0.25), (0.65, 0.25), (0.9, 0.02)),
        literature_flexion=(0.0, 80.0),
        events=(("Foot Strike", 0.12), ("Foot Off", 0.9)),
        source="typical step-up range (no single source), about 0-80 deg"),
    TaskTemplate(
        "walking", "Level walking", 1.1,
        flexion=((0.0, 4), (0.12, 18), (0.25, 10), (0.4, 3), (0.52, 10), (0.62, 38),
                 (0.72, 63), (0.82, 45), (0.92, 12)),
        hip_flexion=((0.0, 28), (0.15, 25), (0.5, -10), (0.6, -5), (0.75, 20), (0.87, 32)),
        hip_adduction=((0.0, 2), (0.15, 7), (0.45, 2), (0.65, -5), (0.85, -2)),
        hip_rotation=((0.0, 3), (0.2, 5), (0.5, -2), (0.7, -5), (0.9, 0)),
        up=((0.0, 0.0), (0.25, 0.02), (0.5, 0.0), (0.75, 0.02)),
        advance=(1.4, 0.0),
        literature_flexion=(0.0, 65.0),
        events=(("Foot Strike", 0.0), ("Foot Off", 0.6)),
        source="Perry & Burnfield 2010; Winter 2009; Kadaba et al. 1990"),
    TaskTemplate(
        "hopping", "Repeated single-leg hopping", 0.5,
        flexion=((0.0, 15), (0.2, 50), (0.3, 58), (0.5, 25), (0.6, 10), (0.8, 18)),
        hip_flexion=((0.0, 15), (0.3, 35), (0.6, 8), (0.8, 15)),
        hip_adduction=((0.0, 0), (0.3, 4), (0.7, -2)),
        hip_rotation=((0.0, 0), (0.3, 3), (0.7, -2)),
        up=((0.0, 0.0), (0.3, -0.08), (0.6, 0.0), (0.8, 0.07)),
        literature_flexion=(10.0, 60.0),
        events=(("Foot Strike", 0.0), ("Foot Off", 0.6)),
        source="Farley & Morgenroth 1999"),
    TaskTemplate(
        "cutting", "Side-step cutting", 1.0,
        flexion=((0.0, 18), (0.15, 45), (0.3, 58), (0.5, 30), (0.62, 12), (0.8, 40),
                 (0.9, 25)),
        hip_flexion=((0.0, 40), (0.3, 38), (0.6, 5), (0.85, 45)),
        hip_adduction=((0.0, -5), (0.2, -12), (0.45, -8), (0.7, 5), (0.9, 0)),
        hip_rotation=((0.0, -5), (0.3, 10), (0.6, 5), (0.85, -8)),
        up=((0.0, 0.0), (0.3, -0.06), (0.6, 0.0), (0.8, 0.03)),
        advance=(3.0, 0.0),
        yaw=((0.0, 0.0), (0.35, 25.0), (0.7, 10.0)),
        literature_flexion=(10.0, 60.0),
        events=(("Foot Strike", 0.0), ("Foot Off", 0.62)),
        source="Besier et al. 2001; McLean et al. 2004"),
    TaskTemplate(
        "running", "Running at about 3.5 m/s", 0.72,
        flexion=((0.0, 15), (0.15, 40), (0.38, 14), (0.55, 60), (0.7, 90), (0.85, 55),
                 (0.95, 20)),
        hip_flexion=((0.0, 35), (0.4, -8), (0.55, 5), (0.8, 45), (0.92, 38)),
        hip_adduction=((0.0, 3), (0.15, 9), (0.4, 2), (0.7, -6)),
        hip_rotation=((0.0, 3), (0.2, 6), (0.5, -3), (0.75, -6)),
        up=((0.0, 0.0), (0.15, -0.04), (0.32, 0.0), (0.42, 0.03), (0.5, 0.0),
            (0.65, -0.04), (0.82, 0.0), (0.92, 0.03)),
        advance=(2.5, 0.0),
        literature_flexion=(10.0, 90.0),
        events=(("Foot Strike", 0.0), ("Foot Off", 0.38)),
        source="Novacheck 1998"),
    TaskTemplate(
        "sit_to_stand", "Sit-to-stand and back to sitting", 3.0,
        flexion=((0.0, 92), (0.1, 95), (0.25, 60), (0.4, 8), (0.45, 0), (0.55, 0),
                 (0.7, 40), (0.85, 88)),
        hip_flexion=((0.0, 85), (0.1, 100), (0.3, 60), (0.45, 3), (0.55, 3), (0.7, 45),
                     (0.85, 80)),
        hip_adduction=((0.0, -3), (0.3, 0), (0.5, 0), (0.8, -2)),
        hip_rotation=((0.0, -2), (0.3, 0), (0.5, 1), (0.8, -1)),
        forward=((0.0, 0.0), (0.12, 0.08), (0.4, 0.15), (0.55, 0.15), (0.8, 0.05)),
        up=((0.0, -0.42), (0.1, -0.4), (0.3, -0.2), (0.45, 0.0), (0.55, 0.0),
            (0.75, -0.25), (0.88, -0.42)),
        literature_flexion=(0.0, 95.0),
        events=(("Seat Off", 0.12), ("Seat On", 0.9)),
        source="Schenkman et al. 1990; Hughes et al. 1996"),
)}


def get_task(name):
    """The template of a task by its code (ValueError listing the codes otherwise)."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; expected one of {', '.join(TASKS)}") from None
