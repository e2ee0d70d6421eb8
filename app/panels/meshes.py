"""Procedural bone meshes for the 3D scene: a right femur and a right tibia (with fibula).

How they are made (:func:`regenerate`): each bone is a signed-distance field built from a
few primitives (ellipsoids, round cones, elliptical sweeps along the long axis) joined
with smooth unions, sampled on a 1.2 mm grid, contoured (flying edges), smoothed
(windowed sinc), decimated (quadric) and written as compressed binary VTK XML files in
``resources/meshes/`` (``python -m app.panels.meshes`` rewrites them). The shapes are
drawn from textbook proportions, not from a scan: they are for orientation, not for
measurement.

Unit frame (ISB, right knee, metres): X anterior, Y proximal, Z to the right (lateral),
the knee joint centre at the origin. The femoral condyles are the generic parallel
mechanism's condyle spheres (METHOD Section 5: centres and radii) and the tibial
compartments are dished down to its contact points, so at full extension the bones touch
where the mechanism's contacts are. The femoral head centre is at ``(0, 0.42, 0)``
(hip-to-knee 0.42 m), the ankle centre (mid-malleoli) at ``(0, -0.40, 0)``.

:func:`bone_polydata` scales a mesh isotropically so that its hip (or ankle) centre lies at
the segment length from the knee, about the joint line so the articular surfaces stay in
contact, and mirrors it (z -> -z) for a left knee.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib.resources import as_file
from pathlib import Path

import numpy as np

#: Bone colour (RGB, 0-1) used by the scene.
BONE_COLOUR = (0.93, 0.84, 0.64)


@dataclass(frozen=True)
class BoneSpec:
    """Where a mesh's landmarks are in its unit frame."""

    name: str
    #: Distance (m) from the knee centre to the far joint centre (hip or ankle).
    ref_length: float
    #: Sign of the far joint along Y (+1 femur: hip above; -1 tibia: ankle below).
    direction: float
    #: Height (m) of the joint line (articular contact) in the unit frame.
    joint_line: float
    #: Sampling box (m): (x0, x1), (y0, y1), (z0, z1).
    box: tuple
    #: Triangles kept after decimation.
    triangles: int


BONES = {
    "femur": BoneSpec("femur", 0.42, +1.0, -0.027,
                      ((-0.045, 0.045), (-0.040, 0.455), (-0.065, 0.080)), 18000),
    "tibia": BoneSpec("tibia", 0.40, -1.0, -0.027,
                      ((-0.040, 0.040), (-0.440, -0.010), (-0.050, 0.055)), 18000),
}


# --------------------------------------------------------------------------- distance fields
def _smin(a, b, k):
    """Smooth union of two distance fields (polynomial, blend width k)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def _smax(a, b, k):
    """Smooth intersection (use with -b for a smooth subtraction)."""
    return -_smin(-a, -b, k)


def _ellipsoid(P, c, r):
    """Approximate distance to an ellipsoid (centre c, radii r)."""
    q = [(P[i] - c[i]) for i in range(3)]
    k0 = np.sqrt(sum((q[i] / r[i]) ** 2 for i in range(3)))
    k1 = np.sqrt(sum((q[i] / r[i] ** 2) ** 2 for i in range(3)))
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


def _round_cone(P, a, b, ra, rb):
    """Distance to a capsule from a to b whose radius goes from ra to rb."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    d = [P[i] - a[i] for i in range(3)]
    h = np.clip(sum(d[i] * ab[i] for i in range(3)) / float(ab @ ab), 0.0, 1.0)
    dist = np.sqrt(sum((d[i] - h * ab[i]) ** 2 for i in range(3)))
    return dist - (ra + h * (rb - ra))


def _sweep(P, y, cx, cz, ax, az, k=0.004, k_top=None):
    """Elliptical sections along Y: centre (cx, cz), half-axes (ax, az) tabulated at y.

    The profiles are interpolated smoothly (PCHIP, no overshoot) and the sweep is capped
    at both ends of the table (rounded by k at the bottom, k_top at the top).
    """
    from scipy.interpolate import PchipInterpolator

    X, Y, Z = P
    yy = np.clip(Y, y[0], y[-1])
    ccx, ccz, aax, aaz = (PchipInterpolator(y, t)(yy) for t in (cx, cz, ax, az))
    r = np.sqrt(((X - ccx) / aax) ** 2 + ((Z - ccz) / aaz) ** 2)
    d = (r - 1.0) * np.minimum(aax, aaz)
    d = _smax(d, y[0] - Y, k)
    return _smax(d, Y - y[-1], k if k_top is None else k_top)


def femur_field(P):
    """Signed distance (m, negative inside) of the right femur at points P = (X, Y, Z)."""
    # Condyles: the mechanism's condyle spheres in the sagittal plane, narrow in z.
    med = _ellipsoid(P, (0.0002, 0.0034, -0.0232), (0.0323, 0.0323, 0.0165))
    lat = _ellipsoid(P, (-0.0033, 0.0021, 0.0262), (0.0282, 0.0282, 0.0150))
    d = _smin(med, lat, 0.002)
    # Epicondyles.
    d = _smin(d, _ellipsoid(P, (0.000, 0.014, -0.037), (0.015, 0.016, 0.010)), 0.008)
    d = _smin(d, _ellipsoid(P, (-0.003, 0.012, 0.034), (0.014, 0.015, 0.009)), 0.008)
    # Trochlea (anterior block joining the condyles) with the patellar groove.
    troch = _ellipsoid(P, (0.010, 0.022, 0.001), (0.024, 0.034, 0.038))
    troch = _smax(troch, -_round_cone(P, (0.040, 0.000, 0.003), (0.038, 0.050, 0.002),
                                      0.010, 0.008), 0.004)
    d = _smin(d, troch, 0.006)
    # Metaphysis and shaft in one sweep: flaring from the condyles, bowed forward, leaning
    # laterally towards the trochanters.
    shaft = _sweep(P, y=[0.005, 0.03, 0.06, 0.09, 0.13, 0.18, 0.26, 0.33, 0.375, 0.40],
                   cx=[-0.004, -0.002, 0.000, 0.001, 0.002, 0.004, 0.005, 0.002, -0.002, -0.004],
                   cz=[0.002, 0.002, 0.003, 0.004, 0.006, 0.012, 0.022, 0.031, 0.038, 0.041],
                   ax=[0.025, 0.024, 0.019, 0.016, 0.014, 0.0135, 0.0135, 0.0145, 0.0165, 0.018],
                   az=[0.039, 0.036, 0.027, 0.019, 0.0148, 0.013, 0.013, 0.015, 0.0195, 0.022],
                   k=0.008)
    d = _smin(d, shaft, 0.010)
    # Intercondylar notch, carved from behind and below between the condyles.
    notch = _round_cone(P, (-0.036, -0.020, 0.001), (0.004, -0.016, 0.002), 0.0095, 0.0075)
    notch = _smin(notch, _round_cone(P, (-0.036, -0.020, 0.001), (-0.030, 0.018, 0.001),
                                     0.0095, 0.007), 0.004)
    d = _smax(d, -notch, 0.003)
    # Greater and lesser trochanters.
    d = _smin(d, _ellipsoid(P, (-0.006, 0.404, 0.050), (0.020, 0.028, 0.014)), 0.010)
    d = _smin(d, _ellipsoid(P, (-0.012, 0.350, 0.023), (0.009, 0.014, 0.008)), 0.012)
    # Neck (neck-shaft angle about 128 deg, slight anteversion) and head.
    d = _smin(d, _round_cone(P, (-0.002, 0.376, 0.040), (0.006, 0.420, 0.000),
                             0.0165, 0.0135), 0.008)
    d = _smin(d, _ellipsoid(P, (0.006, 0.420, 0.000), (0.0235, 0.0235, 0.0235)), 0.004)
    return d


def tibia_field(P):
    """Signed distance (m, negative inside) of the right tibia and fibula at P = (X, Y, Z)."""
    top = -0.0245
    # Shaft narrowing from the condyles to its waist, then widening to the distal end.
    d = _sweep(P, y=[-0.392, -0.375, -0.34, -0.29, -0.22, -0.15, -0.12, -0.085, -0.060,
                     -0.035, top],
               cx=[0.000, 0.000, 0.001, 0.002, 0.003, 0.003, 0.002, 0.000, -0.002, -0.003,
                   -0.003],
               cz=[-0.004, -0.004, -0.004, -0.003, -0.002, -0.001, 0.000, 0.001, 0.002, 0.002,
                   0.002],
               ax=[0.017, 0.018, 0.015, 0.0125, 0.012, 0.013, 0.016, 0.020, 0.024, 0.027,
                   0.027],
               az=[0.021, 0.022, 0.017, 0.013, 0.012, 0.014, 0.019, 0.027, 0.036, 0.0405,
                   0.039], k=0.003, k_top=0.008)
    # Posterior intercondylar area (the plateau is kidney-shaped).
    d = _smax(d, -_round_cone(P, (-0.037, -0.070, 0.001), (-0.035, 0.0, 0.001),
                              0.009, 0.010), 0.005)
    # Slightly concave compartments whose lowest points are the mechanism's contact points.
    R = 0.07
    for c in ((-0.0021, -0.0286, -0.0191), (-0.0028, -0.0261, 0.0244)):
        d = _smax(d, -_ellipsoid(P, (c[0], c[1] + R, c[2]), (R, R, R)), 0.002)
    # Intercondylar eminence (tibial spines).
    d = _smin(d, _ellipsoid(P, (-0.002, -0.028, -0.004), (0.011, 0.0065, 0.004)), 0.003)
    d = _smin(d, _ellipsoid(P, (-0.004, -0.028, 0.007), (0.010, 0.006, 0.004)), 0.003)
    # Anterior crest and tuberosity.
    d = _smin(d, _round_cone(P, (0.017, -0.085, 0.004), (0.010, -0.30, -0.001),
                             0.005, 0.003), 0.008)
    d = _smin(d, _ellipsoid(P, (0.021, -0.072, 0.006), (0.008, 0.024, 0.013)), 0.010)
    # Medial malleolus.
    d = _smin(d, _ellipsoid(P, (0.004, -0.400, -0.024), (0.010, 0.020, 0.007)), 0.008)
    # Fibula: head below the lateral condyle, posterolateral shaft, lateral malleolus.
    fib = _ellipsoid(P, (-0.020, -0.062, 0.036), (0.011, 0.012, 0.010))
    fib = _smin(fib, _round_cone(P, (-0.019, -0.070, 0.035), (-0.012, -0.392, 0.030),
                                 0.0068, 0.0080), 0.006)
    fib = _smin(fib, _ellipsoid(P, (-0.010, -0.404, 0.031), (0.010, 0.021, 0.0075)), 0.010)
    return _smin(d, fib, 0.003)


_FIELDS = {"femur": femur_field, "tibia": tibia_field}


# --------------------------------------------------------------------------- building
def _numpy_to_polydata(points, triangles):
    from vtkmodules.util import numpy_support as ns
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData

    pts = vtkPoints()
    pts.SetData(ns.numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float32), deep=True))
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    cells = vtkCellArray()
    offsets = np.arange(0, 3 * len(tri) + 1, 3, dtype=np.int64)
    cells.SetData(ns.numpy_to_vtkIdTypeArray(offsets, deep=True),
                  ns.numpy_to_vtkIdTypeArray(tri.ravel(), deep=True))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    pd.SetPolys(cells)
    return pd


def _polydata_to_numpy(pd):
    """(points (n, 3) float64, triangles (t, 3) int64) of a triangle-only vtkPolyData."""
    from vtkmodules.util import numpy_support as ns

    points = ns.vtk_to_numpy(pd.GetPoints().GetData()).astype(float)
    polys = pd.GetPolys()
    conn = ns.vtk_to_numpy(polys.GetConnectivityArray()).astype(np.int64)
    offs = ns.vtk_to_numpy(polys.GetOffsetsArray())
    if not np.all(np.diff(offs) == 3):
        raise ValueError("bone meshes must be triangle meshes")
    return points, conn.reshape(-1, 3)


def build_bone(name, voxel=0.0012, triangles=None):
    """Contour, smooth and decimate one bone's distance field; returns a vtkPolyData."""
    from vtkmodules.util import numpy_support as ns
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import (
        vtkFlyingEdges3D,
        vtkPolyDataConnectivityFilter,
        vtkQuadricDecimation,
        vtkTriangleFilter,
        vtkWindowedSincPolyDataFilter,
    )

    spec = BONES[name]
    (x0, x1), (y0, y1), (z0, z1) = spec.box
    nx, ny, nz = (int(round((b - a) / voxel)) + 1 for a, b in spec.box)
    xs, ys, zs = (np.linspace(a, a + (n - 1) * voxel, n) for (a, _), n
                  in zip(spec.box, (nx, ny, nz)))
    # VTK image order: x fastest, so build arrays indexed [z, y, x].
    Z, Y, X = np.meshgrid(zs, ys, xs, indexing="ij")
    field = _FIELDS[name]((X, Y, Z)).astype(np.float32)
    img = vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetOrigin(x0, y0, z0)
    img.SetSpacing(voxel, voxel, voxel)
    img.GetPointData().SetScalars(ns.numpy_to_vtk(field.ravel(), deep=True))
    contour = vtkFlyingEdges3D()
    contour.SetInputData(img)
    contour.SetValue(0, 0.0)
    contour.ComputeNormalsOff()
    contour.ComputeGradientsOff()
    contour.ComputeScalarsOff()
    keep = vtkPolyDataConnectivityFilter()  # drop specks, keep the bone
    keep.SetInputConnection(contour.GetOutputPort())
    keep.SetExtractionModeToLargestRegion()
    if name == "tibia":  # the fibula may be a second piece
        keep.SetExtractionModeToAllRegions()
    smooth = vtkWindowedSincPolyDataFilter()
    smooth.SetInputConnection(keep.GetOutputPort())
    smooth.SetNumberOfIterations(15)
    smooth.SetPassBand(0.08)
    smooth.NormalizeCoordinatesOn()
    smooth.Update()
    n_tri = smooth.GetOutput().GetNumberOfCells()
    target = triangles or spec.triangles
    dec = vtkQuadricDecimation()
    dec.SetInputConnection(smooth.GetOutputPort())
    dec.SetTargetReduction(max(0.0, 1.0 - target / max(n_tri, 1)))
    dec.VolumePreservationOn()
    tri = vtkTriangleFilter()
    tri.SetInputConnection(dec.GetOutputPort())
    tri.Update()
    out = tri.GetOutput()
    points, tris = _polydata_to_numpy(out)
    # Rebuild cleanly (compact ids, no unused points).
    used = np.unique(tris)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    points, tris = points[used], remap[tris]
    if signed_volume(points, tris) < 0:  # wind the triangles counter-clockwise from outside
        tris = tris[:, ::-1]
    return _numpy_to_polydata(points, tris)


def signed_volume(points, triangles):
    """Volume (m^3) enclosed by a closed triangle mesh; negative if wound inwards."""
    v0, v1, v2 = (points[triangles[:, k]] for k in range(3))
    return float(np.sum(np.einsum("ij,ij->i", v0, np.cross(v1, v2))) / 6.0)


def write_vtp(pd, path):
    """Write a mesh as binary, zlib-compressed VTK XML with 32-bit ids."""
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(path))
    w.SetInputData(pd)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    w.SetCompressorTypeToZLib()
    w.SetCompressionLevel(9)
    w.SetHeaderTypeToUInt32()
    w.SetIdTypeToInt32()
    if not w.Write():
        raise OSError(f"could not write {path}")


def regenerate(directory=None):
    """Rebuild ``femur.vtp`` and ``tibia.vtp`` (in ``resources/meshes`` by default).

    Returns
    -------
    dict
        ``{name: (path, size in bytes, triangles)}``.
    """
    if directory is None:
        from solver.resources import resource_path

        with as_file(resource_path("meshes")) as d:
            directory = Path(d)
    directory = Path(directory)
    out = {}
    for name in BONES:
        pd = build_bone(name)
        path = directory / f"{name}.vtp"
        tmp = path.with_suffix(".vtp.tmp")
        write_vtp(pd, tmp)
        tmp.replace(path)
        out[name] = (path, path.stat().st_size, pd.GetNumberOfCells())
    bone_arrays.cache_clear()
    return out


# --------------------------------------------------------------------------- loading
@functools.lru_cache(maxsize=4)
def bone_arrays(name):
    """The shipped mesh of one bone in its unit frame: (points (n, 3), triangles (t, 3))."""
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    from solver.resources import resource_path

    if name not in BONES:
        raise KeyError(f"unknown bone {name!r}; known: {', '.join(BONES)}")
    with as_file(resource_path("meshes", f"{name}.vtp")) as path:
        if not Path(path).exists():
            raise FileNotFoundError(f"{path}: bone mesh missing (run python -m "
                                    f"app.panels.meshes to regenerate it)")
        r = vtkXMLPolyDataReader()
        r.SetFileName(str(path))
        r.Update()
        pd = r.GetOutput()
        if pd.GetNumberOfCells() == 0:
            raise ValueError(f"{path}: empty or unreadable bone mesh")
        points, tris = _polydata_to_numpy(pd)
    points.setflags(write=False)
    tris.setflags(write=False)
    return points, tris


def scale_for(name, length):
    """Isotropic scale putting the far joint centre at ``length`` (m) from the knee centre
    when scaling about the joint line (1 for ``None``)."""
    spec = BONES[name]
    if length is None or not np.isfinite(length) or length <= 0:
        return 1.0
    # c + s (d ref - c) = d length, with c the joint line and d the direction.
    c = spec.direction * spec.joint_line
    return (length - c) / (spec.ref_length - c)


def bone_points(name, length=None, side="right"):
    """Points and triangles of a bone scaled to a segment length and mirrored for a left knee.

    Parameters
    ----------
    name : {"femur", "tibia"}
    length : float or None
        Segment length (m): hip-knee for the femur, knee-ankle for the tibia.
    side : {"right", "left"}

    Returns
    -------
    points : array (n, 3)
        In the segment's knee frame (femur: origin thigh D; tibia: origin shank P).
    triangles : array (t, 3)
        Counter-clockwise seen from outside for either side.
    """
    points, tris = bone_arrays(name)
    s = scale_for(name, length)
    centre = np.array([0.0, BONES[name].joint_line, 0.0])
    p = centre + s * (points - centre)
    if side == "left":
        p = p * np.array([1.0, 1.0, -1.0])
        tris = tris[:, ::-1]
    elif side != "right":
        raise ValueError(f"knee side must be 'right' or 'left', got {side!r}")
    return p, np.array(tris)


def bone_polydata(name, length=None, side="right"):
    """A vtkPolyData (with point normals) of a bone; see :func:`bone_points`."""
    from vtkmodules.vtkFiltersCore import vtkPolyDataNormals

    pd = _numpy_to_polydata(*bone_points(name, length, side))
    normals = vtkPolyDataNormals()
    normals.SetInputData(pd)
    normals.SetFeatureAngle(60.0)
    normals.SplittingOff()
    normals.ConsistencyOn()
    normals.AutoOrientNormalsOff()
    normals.Update()
    out = normals.GetOutput()
    return out


if __name__ == "__main__":
    for bone, (where, size, n) in regenerate().items():
        print(f"{bone}: {where} ({size / 1024:.0f} kB, {n} triangles)")
