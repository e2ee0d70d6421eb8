"""The 3D scene: bones, markers, frames and the knee model at the time cursor.

VTK renders into an offscreen render window; the image is read back
(vtkWindowToImageFilter) and painted by the widget's paintEvent. There is no native GL
child window, so the view works the same under a real display, Xvfb and the Qt offscreen
platform, and ``QWidget.grab()`` shows it (PLATFORM.md). Mouse: left-drag rotates, right-
or middle-drag pans, the wheel zooms, a double-click resets the view.

Content, for the model chosen in the combo box (default: the first solved one): femur and
tibia meshes placed by the model's femur and tibia frames, measured skin markers (one
colour per segment), the model's markers, short segment axes, the knee JCS axes (e1 femur
Z, e2 floating, e3 tibia Y) and, for a parallel mechanism, its contact spheres, tibial
contact planes and ligaments. Before any result only the measured markers are drawn.
A marker highlighted elsewhere (a row of the artefact table,
:mod:`app.panels.highlight`) is ringed in yellow at its measured position and, in a
synthetic trial, where it would be without STA (:meth:`Scene3D.highlight_marker`).
Every pose and point comes from the solver (frames, model markers, mechanism geometry);
a time change only moves actors.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import vtkmodules.vtkRenderingFreeType  # noqa: F401 - text rendering
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401 - the OpenGL backend
from PySide6.QtCore import QPointF, QRect, QSize, Qt
from PySide6.QtGui import QColor, QImage, QPainter
from PySide6.QtWidgets import QCheckBox, QComboBox, QHBoxLayout, QLabel, QVBoxLayout, QWidget
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints, vtkUnsignedCharArray
from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
from vtkmodules.vtkCommonMath import vtkMatrix4x4
from vtkmodules.vtkFiltersCore import vtkGlyph3D
from vtkmodules.vtkFiltersSources import vtkRegularPolygonSource, vtkSphereSource
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkPolyDataMapper,
    vtkRenderer,
    vtkRenderWindow,
    vtkTextActor,
    vtkWindowToImageFilter,
)

from ..deferred_panels import MINIMUM_SIZES
from ..state import MODEL_ORDER, MODEL_SHORT
from .highlight import marker_highlight
from .meshes import BONE_COLOUR, bone_polydata

#: Colours (RGB 0-1).
COLOURS = {
    "background_bottom": (0.80, 0.84, 0.90),
    "background_top": (0.97, 0.98, 1.00),
    "bone": BONE_COLOUR,
    "marker_thigh": (0.80, 0.15, 0.55),
    "marker_shank": (0.10, 0.45, 0.85),
    "marker_model": (0.10, 0.10, 0.12),
    "axis_x": (0.85, 0.10, 0.10),
    "axis_y": (0.10, 0.60, 0.15),
    "axis_z": (0.10, 0.20, 0.90),
    "e1": (0.50, 0.10, 0.75),
    "e2": (0.05, 0.50, 0.50),
    "e3": (0.30, 0.30, 0.30),
    "ligament": (0.95, 0.50, 0.05),
    "contact_sphere": (0.35, 0.60, 0.95),
    "contact_plane": (0.15, 0.65, 0.30),
    "text": (0.10, 0.10, 0.15),
    "truth": (0.10, 0.65, 0.20),
    "highlight": (1.00, 0.85, 0.00),
}
BONE_OPACITY = 0.55
#: Ghost bones at a synthetic trial's true poses: green, see-through.
GHOST_OPACITY = 0.25
MARKER_RADIUS = 0.008  # m, measured skin markers
MODEL_MARKER_RADIUS = 0.0045
#: A highlighted marker: a see-through yellow sphere around it.
HIGHLIGHT_RADIUS = 0.015
AXIS_LENGTH = 0.07  # segment frames
JCS_LENGTH = 0.06  # half length of the JCS axis lines
#: Radius (m) of the discs showing the tibial contact planes.
PLANE_RADIUS = 0.014
#: Initial camera distance (m) and view angle (deg): frames hip to ankle.
CAMERA_DISTANCE = 1.6
VIEW_ANGLE = 30.0


def _nearest_indices(t_from, t_to):
    """Index into ``t_from`` of the sample nearest to each time of ``t_to``."""
    t_from, t_to = np.asarray(t_from, float), np.asarray(t_to, float)
    if len(t_from) == 0:
        return np.zeros(len(t_to), dtype=int)
    i = np.clip(np.searchsorted(t_from, t_to), 1, max(len(t_from) - 1, 1))
    i = np.minimum(i, len(t_from) - 1)
    left = np.maximum(i - 1, 0)
    pick_left = np.abs(t_to - t_from[left]) <= np.abs(t_from[i] - t_to)
    return np.where(pick_left, left, i)


def _matrix4(R, o):
    """vtkMatrix4x4 of a rotation R (3, 3) and origin o (3,)."""
    m = vtkMatrix4x4()
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, o
    m.DeepCopy(M.ravel())
    return m


def _set_matrix(matrix, R, o):
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, o
    matrix.DeepCopy(M.ravel())
    matrix.Modified()


class _Points:
    """A set of spheres (glyphs) whose centres are updated in place."""

    def __init__(self, renderer, colour, radius, opacity=1.0):
        self.points = vtkPoints()
        self.poly = vtkPolyData()
        self.poly.SetPoints(self.points)
        self.sphere = vtkSphereSource()  # kept: a source must outlive its consumers
        self.sphere.SetRadius(radius)
        self.sphere.SetThetaResolution(16)
        self.sphere.SetPhiResolution(12)
        self.glyph = vtkGlyph3D()
        self.glyph.SetInputData(self.poly)
        self.glyph.SetSourceConnection(self.sphere.GetOutputPort())
        self.glyph.ScalingOff()
        self.mapper = vtkPolyDataMapper()
        self.mapper.SetInputConnection(self.glyph.GetOutputPort())
        self.actor = vtkActor()
        self.actor.SetMapper(self.mapper)
        p = self.actor.GetProperty()
        p.SetColor(*colour)
        p.SetOpacity(opacity)
        p.SetSpecular(0.3)
        renderer.AddActor(self.actor)

    def set(self, xyz):
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
        self.points.SetNumberOfPoints(len(xyz))
        for k, p in enumerate(xyz):
            self.points.SetPoint(k, *p)
        self.points.Modified()
        self.poly.Modified()
        self.actor.SetVisibility(len(xyz) > 0)


class _Lines:
    """Coloured line segments (pairs of points) updated in place."""

    def __init__(self, renderer, colours, width=3.0, opacity=1.0):
        n = len(colours)
        self.points = vtkPoints()
        self.points.SetNumberOfPoints(2 * n)
        lines = vtkCellArray()
        for k in range(n):
            lines.InsertNextCell(2)
            lines.InsertCellPoint(2 * k)
            lines.InsertCellPoint(2 * k + 1)
        rgb = vtkUnsignedCharArray()
        rgb.SetNumberOfComponents(3)
        for c in colours:
            rgb.InsertNextTuple3(*(int(255 * v) for v in c))
        self.poly = vtkPolyData()
        self.poly.SetPoints(self.points)
        self.poly.SetLines(lines)
        self.poly.GetCellData().SetScalars(rgb)
        self.mapper = vtkPolyDataMapper()
        self.mapper.SetInputData(self.poly)
        self.actor = vtkActor()
        self.actor.SetMapper(self.mapper)
        p = self.actor.GetProperty()
        p.SetLineWidth(width)
        p.SetOpacity(opacity)
        p.RenderLinesAsTubesOn()
        p.LightingOff()
        renderer.AddActor(self.actor)
        self.n = n

    def set(self, starts, ends):
        starts, ends = np.asarray(starts, float), np.asarray(ends, float)
        ok = bool(np.all(np.isfinite(starts)) and np.all(np.isfinite(ends)))
        if ok:
            for k in range(self.n):
                self.points.SetPoint(2 * k, *starts[k])
                self.points.SetPoint(2 * k + 1, *ends[k])
            self.points.Modified()
            self.poly.Modified()
        self.actor.SetVisibility(ok)


class Scene3D(QWidget):
    """3D view of the knee at the time cursor (see the module docstring)."""

    def __init__(self, state, parent=None):
        super().__init__(parent)
        self.state = state
        self.setMinimumSize(*MINIMUM_SIZES["scene"])  # its placeholder's too
        self.setAttribute(Qt.WA_OpaquePaintEvent, True)
        self.setMouseTracking(False)
        self.code = None  # model shown
        self._user_choice = False
        self._image = None
        self._dirty = True
        self._closed = False
        self._drag = None
        self._focus = None  # point the camera follows
        self._error = None  # why the view could not render, if it could not
        self.render_seconds = float("nan")
        self._pose = None  # per-frame arrays of the shown model
        self._solve_index = np.zeros(0, dtype=int)
        self.actors = {}  # name -> vtkActor, for tests and inspection
        self._mechanism = []  # VTK objects of the shown mechanism (sources kept alive)
        self._mechanism_actors = []
        self._ligaments = None  # (lines, femur points, tibia points) of the shown mechanism
        self._highlight = ""  # label of the marker highlighted ("" none)

        self.combo = QComboBox(self)
        self.combo.setToolTip("Knee model shown in the 3D view")
        self.combo.setSizeAdjustPolicy(QComboBox.AdjustToContents)
        self.combo.activated.connect(self._on_combo)
        self.follow = QCheckBox("Follow knee", self)
        self.follow.setChecked(True)
        self.follow.setToolTip("Keep the camera on the knee when the time changes")
        bar = QHBoxLayout()
        bar.setContentsMargins(6, 6, 6, 6)
        bar.addWidget(self.combo)
        bar.addWidget(self.follow)
        bar.addStretch(1)
        # The legend is a strip under the rendered view, never drawn over the bones.
        self.legend = QLabel(self)
        self.legend.setObjectName("scene_legend")
        self.legend.setWordWrap(True)
        self.legend.setAutoFillBackground(True)
        self.legend.setStyleSheet("background: #f4f6fa; color: #1a1a26; font-size: 8pt;"
                                  "padding: 2px 6px;")
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
        lay.addLayout(bar)
        lay.addStretch(1)
        lay.addWidget(self.legend)

        self._build_vtk()
        s = state
        s.sig_study_loaded.connect(self._on_loaded)
        s.sig_result.connect(self._on_result)
        if hasattr(s, "sig_stale"):
            s.sig_stale.connect(lambda code: code == self.code and self.show_model(
                code, user=self._user_choice))
        s.sig_results_cleared.connect(self._on_cleared)
        s.sig_time.connect(self._on_time)
        s.sig_settings_changed.connect(self._on_settings)
        s.sig_selection.connect(lambda frames: self._update_selection())
        hub = marker_highlight(s)
        hub.sig_changed.connect(self.highlight_marker)
        self._highlight = hub.label
        if s.prepared is not None:
            self._on_loaded()
            for code in list(s.runs):
                self._on_result(code)

    # ------------------------------------------------------------------ VTK
    def _build_vtk(self):
        self._rw = vtkRenderWindow()
        self._rw.SetOffScreenRendering(1)
        self._rw.SetMultiSamples(0)
        self._rw.SetSize(max(self.width(), 1), max(self.height(), 1))
        self.renderer = vtkRenderer()
        self.renderer.GradientBackgroundOn()
        self.renderer.SetBackground(*COLOURS["background_bottom"])
        self.renderer.SetBackground2(*COLOURS["background_top"])
        self._rw.AddRenderer(self.renderer)
        self._w2i = vtkWindowToImageFilter()
        self._w2i.SetInput(self._rw)
        self._w2i.SetInputBufferTypeToRGB()
        self._w2i.ReadFrontBufferOff()
        self._w2i.ShouldRerenderOff()  # render_now renders just before reading
        cam = self.renderer.GetActiveCamera()
        cam.SetViewAngle(VIEW_ANGLE)

        # Time and model: one line in the bottom right corner (the bones are centred,
        # the model choice is top left).
        self.label = vtkTextActor()
        self.label.GetPositionCoordinate().SetCoordinateSystemToNormalizedViewport()
        self.label.GetPositionCoordinate().SetValue(0.98, 0.02)
        tp = self.label.GetTextProperty()
        tp.SetFontSize(13)
        tp.SetColor(*COLOURS["text"])
        tp.SetJustificationToRight()
        tp.SetVerticalJustificationToBottom()
        self.renderer.AddViewProp(self.label)

        # Markers: measured (per segment) and the shown model's.
        self._markers = {
            "markers_thigh": _Points(self.renderer, COLOURS["marker_thigh"], MARKER_RADIUS, 0.9),
            "markers_shank": _Points(self.renderer, COLOURS["marker_shank"], MARKER_RADIUS, 0.9),
            "markers_model": _Points(self.renderer, COLOURS["marker_model"],
                                     MODEL_MARKER_RADIUS),
        }
        # Frames selected in another panel: the knee point at each of them, in yellow.
        self._markers["selection"] = _Points(self.renderer, (1.0, 0.8, 0.0),
                                             MARKER_RADIUS * 1.3, 0.95)
        self._markers["highlight"] = _Points(self.renderer, COLOURS["highlight"],
                                             HIGHLIGHT_RADIUS, 0.45)
        self._markers["highlight"].set(np.zeros((0, 3)))
        for name, pts in self._markers.items():
            self.actors[name] = pts.actor
        # Segment frames: local axes drawn once, placed by a matrix.
        self._frames = {}
        for seg in ("femur", "tibia"):
            lines = _Lines(self.renderer, [COLOURS["axis_x"], COLOURS["axis_y"],
                                           COLOURS["axis_z"]], width=3.0)
            lines.set(np.zeros((3, 3)), AXIS_LENGTH * np.eye(3))
            matrix = _matrix4(np.eye(3), np.zeros(3))
            lines.actor.SetUserMatrix(matrix)
            self._frames[seg] = (lines, matrix)
            self.actors[f"frame_{seg}"] = lines.actor
        self._jcs = _Lines(self.renderer, [COLOURS["e1"], COLOURS["e2"], COLOURS["e3"]],
                           width=5.0)
        self.actors["jcs"] = self._jcs.actor
        self._bones = {}
        self._ghost = None
        self._show_model_actors(False)
        self._update_legend()

    def _build_bones(self):
        """Femur and tibia meshes scaled to the subject's segments (once per study)."""
        for _, (actor, _m, _pd) in self._bones.items():
            self.renderer.RemoveActor(actor)
        self._bones = {}
        kin = self.state.prepared.model.kinematics
        for seg, params in (("femur", kin.thigh), ("tibia", kin.shank)):
            try:
                pd = bone_polydata(seg, params.length, kin.side)
            except (OSError, ValueError) as err:
                self.state.sig_message.emit("warning", f"3D scene: {err}")
                continue
            mapper = vtkPolyDataMapper()
            mapper.SetInputData(pd)
            actor = vtkActor()
            actor.SetMapper(mapper)
            p = actor.GetProperty()
            p.SetColor(*COLOURS["bone"])
            p.SetOpacity(BONE_OPACITY)
            p.SetSpecular(0.15)
            p.SetSpecularPower(20)
            p.BackfaceCullingOn()
            matrix = _matrix4(np.eye(3), np.zeros(3))
            actor.SetUserMatrix(matrix)
            actor.SetVisibility(False)
            self.renderer.AddActor(actor)
            self._bones[seg] = (actor, matrix, pd)
            self.actors[seg] = actor
        self._build_ghosts()

    def _build_ghosts(self):
        """Semi-transparent bones at the truth's poses (a synthetic study's "truth")."""
        for name in ("ghost_femur", "ghost_tibia", "sta_vectors", "markers_no_sta"):
            actor = self.actors.pop(name, None)
            if actor is not None:
                self.renderer.RemoveActor(actor)
        self._ghost = None
        p = self.state.prepared
        truth = getattr(p, "truth", None)
        if truth is None:
            return
        kin = p.model.kinematics
        Rf, of = kin.femur_frame(truth["x"])
        Rt, ot = kin.tibia_frame(truth["x"])
        self._ghost = {"index": _nearest_indices(truth["time"], p.time_solve),
                       "femur": (Rf, of), "tibia": (Rt, ot), "matrices": {}}
        if truth.get("markers") is not None:
            # The artefact: each skin marker's position without STA (small green dots)
            # and a line from there to the measured marker.
            clean = truth["markers"]
            lines = _Lines(self.renderer, [COLOURS["truth"]] * clean.shape[1], width=2.0)
            dots = _Points(self.renderer, COLOURS["truth"], MODEL_MARKER_RADIUS * 0.8)
            self._ghost.update(clean=clean, lines=lines, dots=dots)
            self.actors["sta_vectors"], self.actors["markers_no_sta"] = lines.actor, dots.actor
        for seg in ("femur", "tibia"):
            if seg not in self._bones:
                continue
            mapper = vtkPolyDataMapper()
            mapper.SetInputData(self._bones[seg][2])  # the same mesh as the model's bone
            actor = vtkActor()
            actor.SetMapper(mapper)
            prop = actor.GetProperty()
            prop.SetColor(*COLOURS["truth"])
            prop.SetOpacity(GHOST_OPACITY)
            prop.BackfaceCullingOn()
            matrix = _matrix4(np.eye(3), np.zeros(3))
            actor.SetUserMatrix(matrix)
            self.renderer.AddActor(actor)
            self._ghost["matrices"][seg] = matrix
            self.actors[f"ghost_{seg}"] = actor

    def _update_ghosts(self, k):
        """Place the ghost bones at the truth's pose nearest to solve frame ``k``."""
        g = self._ghost
        if g is None:
            return
        j = int(g["index"][k])
        for seg, matrix in g["matrices"].items():
            R, o = g[seg]
            ok = bool(np.all(np.isfinite(R[j])) and np.all(np.isfinite(o[j])))
            if ok:
                _set_matrix(matrix, R[j], o[j])
            self.actors[f"ghost_{seg}"].SetVisibility(ok)
        if "clean" in g:
            clean = g["clean"][j]
            measured = self.state.prepared.markers[k]
            # A marker missing at this frame draws no vector (zero length).
            ends = np.where(np.isfinite(measured), measured, clean)
            g["dots"].set(clean)
            g["lines"].set(clean, ends)

    def _clear_mechanism(self):
        for actor in self._mechanism_actors:
            self.renderer.RemoveActor(actor)
        self._mechanism, self._mechanism_actors, self._ligaments = [], [], None
        for name in [n for n in self.actors if n.startswith("mechanism_")]:
            del self.actors[name]

    def _build_mechanism(self, geometry, ligaments):
        """Contact spheres and planes (in the femur/tibia frames) and ligament lines."""
        femur_m, tibia_m = self._frames["femur"][1], self._frames["tibia"][1]
        radii = geometry.get("radii") or {}
        for side in ("medial", "lateral"):
            centre = geometry["femur"].get(f"{side}_condyle_centre")
            if centre is not None and side in radii:
                src = vtkSphereSource()
                src.SetCenter(*centre)
                src.SetRadius(float(radii[side]))
                src.SetThetaResolution(36)
                src.SetPhiResolution(24)
                self._add_mechanism_actor(f"mechanism_sphere_{side}", src, femur_m,
                                          COLOURS["contact_sphere"], 0.18)
            point = geometry["tibia"].get(f"{side}_contact")
            normal = geometry.get("normals", {}).get(side)
            if point is not None and normal is not None:
                src = vtkRegularPolygonSource()
                src.SetCenter(*point)
                src.SetNormal(*normal)
                src.SetRadius(PLANE_RADIUS)
                src.SetNumberOfSides(40)
                self._add_mechanism_actor(f"mechanism_plane_{side}", src, tibia_m,
                                          COLOURS["contact_plane"], 0.85)
        if ligaments:
            lines = _Lines(self.renderer, [COLOURS["ligament"]] * len(ligaments), width=4.0)
            self._mechanism.append(lines)
            self._mechanism_actors.append(lines.actor)
            self.actors["mechanism_ligaments"] = lines.actor
            self._ligaments = (lines, np.array([geometry["femur"][k] for k in ligaments]),
                               np.array([geometry["tibia"][k] for k in ligaments]))

    def _add_mechanism_actor(self, name, src, matrix, colour, opacity):
        mapper = vtkPolyDataMapper()
        mapper.SetInputConnection(src.GetOutputPort())
        actor = vtkActor()
        actor.SetMapper(mapper)
        actor.SetUserMatrix(matrix)
        p = actor.GetProperty()
        p.SetColor(*colour)
        p.SetOpacity(opacity)
        p.SetAmbient(0.45)
        p.SetDiffuse(0.6)
        self.renderer.AddActor(actor)
        self._mechanism += [src, mapper]
        self._mechanism_actors.append(actor)
        self.actors[name] = actor

    def _show_model_actors(self, on):
        for name in ("markers_model", "frame_femur", "frame_tibia", "jcs", "femur", "tibia"):
            actor = self.actors.get(name)
            if actor is not None:
                actor.SetVisibility(on)
        for actor in self._mechanism_actors:
            actor.SetVisibility(on)

    def _update_legend(self):
        parts = ["markers: thigh magenta, shank blue" + (", model black" if self.code else "")]
        if self.code is not None:
            parts += ["axes: X red, Y green, Z blue", "JCS: e1 violet, e2 teal, e3 grey"]
            if self._ligaments is not None:
                parts.append("contact spheres and planes, ligaments orange")
        if getattr(self, "_ghost", None) is not None:
            parts.append("true bones: green ghosts" + (
                "; green lines: each marker's artefact (from where it would be without STA)"
                if "clean" in self._ghost else ""))
        if self._highlight:
            parts.append(f"yellow: {self._highlight}")
        self.legend.setText(" · ".join(parts))

    def view_rect(self):
        """The part of the widget the 3D view is painted in: above the legend strip."""
        bottom = self.legend.geometry().top() if self.legend.isVisible() else self.height()
        return QRect(0, 0, self.width(), max(bottom, 1))

    # --------------------------------------------------------------- rendering
    def render_now(self):
        """Render the scene synchronously and keep the image for painting."""
        if self._closed:
            return
        target = self._target_size()
        w, h = target.width(), target.height()
        if tuple(self._rw.GetSize()) != (w, h):
            self._rw.SetSize(w, h)
        # The view angle spans the narrower side, so a tall dock still holds the leg.
        self.renderer.GetActiveCamera().SetUseHorizontalViewAngle(w < h)
        t0 = time.perf_counter()
        self.renderer.ResetCameraClippingRange()
        self._rw.Render()
        self._w2i.Modified()
        self._w2i.Update()
        img = self._w2i.GetOutput()
        nx, ny, _ = img.GetDimensions()
        arr = vtk_to_numpy(img.GetPointData().GetScalars()).reshape(ny, nx, -1)[::-1, :, :3]
        arr = np.ascontiguousarray(arr)
        qimg = QImage(arr.data, nx, ny, 3 * nx, QImage.Format_RGB888).copy()
        qimg.setDevicePixelRatio(self.devicePixelRatioF())
        self._image = qimg
        self._dirty = False
        self.render_seconds = time.perf_counter() - t0
        self.update()
        return qimg

    def image(self):
        """The last rendered image (QImage), rendering first if needed."""
        if self._dirty or self._image is None:
            self.render_now()
        return self._image

    def save_png(self, path, size=None):
        """Render at ``size`` (w, h pixels; default the view's), anti-aliased, to a PNG."""
        self._export_size = QSize(*size) if size is not None else None
        self.renderer.UseFXAAOn()  # ~20 ms a frame in software: for exports only
        try:
            img = self.render_now()
        finally:
            self.renderer.UseFXAAOff()
            self._export_size = None
        ok = img is not None and img.save(str(path))
        if size is not None:
            self._request_render()  # back to the widget's size at the next paint
        return ok

    def _request_render(self):
        self._dirty = True
        self.update()

    def paintEvent(self, event):  # noqa: N802 - Qt naming
        painter = QPainter(self)
        if not self._closed and (self._dirty or self._image is None
                                 or self._image.size() != self._target_size()):
            try:
                self.render_now()
            except Exception as err:  # noqa: BLE001 - a broken GL must not take the app down
                self._closed = True
                self._error = str(err)
        view = self.view_rect()
        if self._image is not None:
            painter.drawImage(view, self._image)
        else:
            painter.fillRect(view, QColor(220, 225, 232))
            painter.drawText(QPointF(12, view.height() / 2), "3D view unavailable")
        painter.end()

    def _target_size(self):
        if getattr(self, "_export_size", None) is not None:
            return self._export_size
        dpr = self.devicePixelRatioF()
        view = self.view_rect()
        return QSize(max(int(view.width() * dpr), 1), max(int(view.height() * dpr), 1))

    def resizeEvent(self, event):  # noqa: N802
        self._dirty = True
        super().resizeEvent(event)

    def shutdown(self):
        """Release the render window (call before the widget goes away)."""
        if self._closed:
            return
        self._closed = True
        self._clear_mechanism()
        self.renderer.RemoveAllViewProps()
        self._rw.Finalize()

    # --------------------------------------------------------------- reactions
    def _on_loaded(self):
        p = self.state.prepared
        self.code, self._user_choice, self._pose = None, False, None
        self._clear_mechanism()
        self._solve_index = _nearest_indices(p.time_solve, p.time_compare)
        self._build_bones()
        self._refresh_combo()
        self._show_model_actors(False)
        self._update_legend()
        self._update_frame()
        self._axes = camera_axes(p)
        self.reset_camera()

    def _on_cleared(self):
        self.code, self._user_choice, self._pose = None, False, None
        self._clear_mechanism()
        self._refresh_combo()
        self._show_model_actors(False)
        if self.state.prepared is not None:
            self._update_frame()

    def _on_result(self, code):
        self._refresh_combo()
        solved = self._solved()
        if not self._user_choice and solved and solved[0] != self.code:
            self.show_model(solved[0], user=False)
        elif code == self.code:
            self.show_model(code, user=self._user_choice)  # new solution of the shown model

    def _on_settings(self, what):
        if what == "models":
            self._refresh_combo()
            if self.code is not None and self.code not in self.state.runs:
                solved = self._solved()
                self.show_model(solved[0] if solved else None, user=False)

    def _on_time(self, index):
        if self.state.prepared is not None:
            self._update_frame()

    def _on_combo(self, index):
        code = self.combo.itemData(index)
        if code:
            self.show_model(code, user=True)

    def _label(self):
        run = self.state.runs.get(self.code)
        label = getattr(run, "label", None) or MODEL_SHORT.get(self.code, str(self.code))
        # Results that no longer match the settings say so here too.
        return label + (" (stale)" if getattr(self.state, "stale", {}).get(self.code) else "")

    def _solved(self):
        return [c for c in MODEL_ORDER if c in self.state.runs]

    def _refresh_combo(self):
        self.combo.blockSignals(True)
        self.combo.clear()
        solved = self._solved()
        for k, code in enumerate(solved):
            self.combo.addItem(MODEL_SHORT.get(code, code), code)
            self.combo.setItemData(k, self.state.runs[code].label, Qt.ToolTipRole)
        if not solved:
            self.combo.addItem("Markers only", None)
        if self.code in solved:
            self.combo.setCurrentIndex(solved.index(self.code))
        self.combo.setEnabled(bool(solved))
        self.combo.blockSignals(False)

    # ------------------------------------------------------------------ model
    def show_model(self, code, user=True):
        """Show one solved model (``None``: the measured markers only)."""
        self._user_choice = bool(user) and code is not None
        self._clear_mechanism()
        run = self.state.runs.get(code) if code else None
        if run is None:
            self.code, self._pose = None, None
            self._show_model_actors(False)
        else:
            self.code = code
            self._pose = self._poses(run)
            joint = getattr(run, "joint", None)
            if joint is not None and hasattr(joint, "scene_geometry"):
                kin = self.state.prepared.model.kinematics
                geometry = joint.scene_geometry(kin)
                self._build_mechanism(geometry, _ligaments_of(joint, geometry))
        self._refresh_combo()
        self._update_legend()
        self._update_frame()
        self._update_selection()

    def highlight_marker(self, label):
        """Ring the marker ``label`` at every frame ("" or None: none), at its measured
        position and, with a synthetic truth, where it would be without STA; a label the
        trial does not hold rings nothing."""
        self._highlight = str(label or "")
        self._update_legend()
        if self.state.prepared is not None:
            self._update_frame()

    def highlighted(self):
        """The label of the marker ringed ("" none)."""
        return self._highlight

    def _highlight_points(self, k):
        """Where the highlighted marker is at solve frame ``k`` (and without STA)."""
        p = self.state.prepared
        names = list(p.model.marker_names)
        if self._highlight not in names:
            return np.zeros((0, 3))
        j = names.index(self._highlight)
        pts = [p.markers[k, j]]
        g = self._ghost
        if g is not None and "clean" in g:
            pts.append(g["clean"][int(g["index"][k]), j])
        return np.array(pts)

    def _update_selection(self):
        """Mark the knee point (thigh's knee centre) at every selected frame."""
        st = self.state
        frames = np.asarray(st.selection, dtype=int)
        pts = np.zeros((0, 3))
        if st.prepared is not None and frames.size and len(self._solve_index):
            ks = self._solve_index[np.clip(frames, 0, len(self._solve_index) - 1)]
            if self._pose is not None:
                pts = self._pose["of"][ks]
            else:
                pts = np.nanmean(st.prepared.markers[ks], axis=1)
        self._markers["selection"].set(pts)
        self._request_render()

    def _poses(self, run):
        """Frames, model markers and knee points of a model at every solve frame."""
        p = self.state.prepared
        kin = p.model.kinematics
        x = np.asarray(run.result.x, float)
        Rf, of = kin.femur_frame(x)
        Rt, ot = kin.tibia_frame(x)
        return {"x_ok": np.all(np.isfinite(x), axis=1), "Rf": Rf, "of": of, "Rt": Rt, "ot": ot,
                "markers": p.model.markers_from_x(x), "jcs": kin.jcs_axes(x)}

    # ----------------------------------------------------------------- update
    def _update_frame(self):
        """Move every actor to the time cursor (no actor is rebuilt)."""
        st = self.state
        p = st.prepared
        if p is None or len(self._solve_index) == 0:
            return
        i = int(np.clip(st.time_index, 0, len(self._solve_index) - 1))
        k = int(self._solve_index[i])
        seg = p.model.marker_segment
        measured = p.markers[k]
        self._markers["markers_thigh"].set(measured[seg == 0])
        self._markers["markers_shank"].set(measured[seg == 1])
        self._markers["highlight"].set(self._highlight_points(k))
        self._update_ghosts(k)
        t = p.time_compare[i] if len(p.time_compare) else 0.0
        text = f"t = {t:.3f} s"
        focus = None
        pose = self._pose
        if pose is not None and pose["x_ok"][k]:
            Rf, of, Rt, ot = pose["Rf"][k], pose["of"][k], pose["Rt"][k], pose["ot"][k]
            for name, (R, o) in (("femur", (Rf, of)), ("tibia", (Rt, ot))):
                if name in self._bones:
                    _set_matrix(self._bones[name][1], R, o)
                _set_matrix(self._frames[name][1], R, o)
            self._markers["markers_model"].set(pose["markers"][k])
            e1, e2, e3 = pose["jcs"][0][k], pose["jcs"][1][k], pose["jcs"][2][k]
            mid = 0.5 * (of + ot)
            self._jcs.set([of - JCS_LENGTH * e1, mid - JCS_LENGTH * e2, ot - JCS_LENGTH * e3],
                          [of + JCS_LENGTH * e1, mid + JCS_LENGTH * e2, ot + JCS_LENGTH * e3])
            if self._ligaments is not None:
                lines, fem, tib = self._ligaments
                lines.set(fem @ Rf.T + of, tib @ Rt.T + ot)
            self._show_model_actors(True)
            text += f"   {self._label()}"
            focus = of
        else:
            self._show_model_actors(False)
            if pose is not None:
                text += f"   {self._label()}: not solved at this frame"
            else:
                text += "   measured markers"
        if focus is None and np.isfinite(measured).any():
            focus = np.nanmean(measured, axis=0)
        self.label.SetInput(text)
        if focus is not None:
            if self._focus is not None and self.follow.isChecked():
                cam = self.renderer.GetActiveCamera()
                d = np.asarray(focus) - self._focus
                cam.SetFocalPoint(*(np.array(cam.GetFocalPoint()) + d))
                cam.SetPosition(*(np.array(cam.GetPosition()) + d))
            self._focus = np.asarray(focus, float)
        self._request_render()

    # ----------------------------------------------------------------- camera
    def reset_camera(self):
        """Look at the knee from the lateral side, a little from the front and above.

        The directions come from the segments in the lab (:func:`camera_axes`): lab
        frames are not all Y-up (OTTAWA's is Z-up), so the view is never assumed.
        """
        p = self.state.prepared
        cam = self.renderer.GetActiveCamera()
        if p is None:
            return
        if getattr(self, "_axes", None) is None:
            self._axes = camera_axes(p)
        up, ant, lateral = self._axes
        view = 0.85 * lateral + 0.45 * ant + 0.25 * up
        view /= np.linalg.norm(view)
        focus = self._focus if self._focus is not None else np.zeros(3)
        # At this distance the view holds hip to ankle around the knee.
        cam.SetFocalPoint(*focus)
        cam.SetPosition(*(focus + CAMERA_DISTANCE * view))
        cam.SetViewUp(*up)
        cam.SetViewAngle(VIEW_ANGLE)
        cam.OrthogonalizeViewUp()
        self._request_render()

    def mousePressEvent(self, event):  # noqa: N802
        self._drag = (event.button(), event.position())
        event.accept()

    def mouseMoveEvent(self, event):  # noqa: N802
        if self._drag is None:
            return
        button, last = self._drag
        pos = event.position()
        dx, dy = pos.x() - last.x(), pos.y() - last.y()
        self._drag = (button, pos)
        if button == Qt.LeftButton:
            self.rotate(dx, dy)
        else:
            self.pan(dx, dy)

    def mouseReleaseEvent(self, event):  # noqa: N802
        self._drag = None

    def mouseDoubleClickEvent(self, event):  # noqa: N802
        self.reset_camera()

    def wheelEvent(self, event):  # noqa: N802
        self.zoom(1.15 ** (event.angleDelta().y() / 120.0))
        event.accept()

    def rotate(self, dx, dy):
        """Orbit the camera: dx, dy in pixels."""
        cam = self.renderer.GetActiveCamera()
        cam.Azimuth(-0.4 * dx)
        cam.Elevation(0.4 * dy)
        cam.OrthogonalizeViewUp()
        self._request_render()

    def pan(self, dx, dy):
        """Move the camera in its view plane: dx, dy in pixels."""
        cam = self.renderer.GetActiveCamera()
        fp, pos = np.array(cam.GetFocalPoint()), np.array(cam.GetPosition())
        dist = np.linalg.norm(pos - fp)
        up = np.array(cam.GetViewUp())
        right = np.cross(fp - pos, up)
        right /= max(np.linalg.norm(right), 1e-12)
        per_pixel = 2.0 * dist * np.tan(np.radians(cam.GetViewAngle()) / 2) / max(self.height(),
                                                                                  1)
        shift = per_pixel * (-dx * right + dy * up)
        cam.SetFocalPoint(*(fp + shift))
        cam.SetPosition(*(pos + shift))
        self._request_render()

    def zoom(self, factor):
        """Dolly towards the focal point (factor > 1 zooms in)."""
        self.renderer.GetActiveCamera().Dolly(float(factor))
        self._request_render()

    def sizeHint(self):  # noqa: D102
        return QSize(640, 450)


def _snap_to_axis(v, tolerance_deg=30.0):
    """The lab axis closest to v if within the tolerance (vertical of the lab), else v."""
    v = np.asarray(v, float) / max(np.linalg.norm(v), 1e-12)
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= np.cos(np.radians(tolerance_deg)):
        axis = np.zeros(3)
        axis[k] = np.sign(v[k])
        return axis
    return v


def _unit(v, fallback):
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    return v / n if np.isfinite(n) and n > 1e-9 else np.asarray(fallback, float)


def camera_axes(prepared, max_frames=200):
    """(up, anterior, lateral) unit vectors, in the lab, to look at the knee from.

    Up is the leg's long axis, towards the hip: the thigh's and the shank's long axes
    (femur and tibia Y) averaged over the trial, snapped to the nearest lab axis when
    within 45 degrees of it (the lab's vertical, whichever it is: OTTAWA's lab is Z-up,
    others Y-up); a flexed knee's thigh and shank lean opposite ways, so their mean
    stays near the vertical. Anterior is the femur's X and lateral its Z (-Z for a left
    knee), made perpendicular to up. The poses are the marker-based rigid fits the
    solver starts from (:func:`solver.solve.initial_guess`), so the camera is right
    before any model is solved; without them, up is from the shank markers to the thigh
    markers.

    Parameters
    ----------
    prepared : solver.study.run.Prepared
    max_frames : int
        At most this many frames (evenly spaced) are fitted.

    Returns
    -------
    tuple of ndarray (3,)
    """
    from solver.solve import initial_guess

    model, markers = prepared.model, np.asarray(prepared.markers, float)
    kin = model.kinematics
    step = max(1, len(markers) // max_frames)
    up = ant = right = None
    if len(markers):
        with np.errstate(all="ignore"):
            x0 = initial_guess(model, markers[::step])
            Rf = np.asarray(kin.femur_frame(x0)[0], float).reshape(-1, 3, 3)
            Rt = np.asarray(kin.tibia_frame(x0)[0], float).reshape(-1, 3, 3)
        ok = np.all(np.isfinite(Rf.reshape(len(Rf), 9)), axis=1) & \
            np.all(np.isfinite(Rt.reshape(len(Rt), 9)), axis=1)
        if ok.any():
            ant, right = Rf[ok, :, 0].mean(axis=0), Rf[ok, :, 2].mean(axis=0)
            up = Rf[ok, :, 1].mean(axis=0) + Rt[ok, :, 1].mean(axis=0)
    if up is None:
        seg = np.asarray(model.marker_segment)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a segment without markers
            up = (np.nanmean(markers[:, seg == 0].reshape(-1, 3), axis=0)
                  - np.nanmean(markers[:, seg == 1].reshape(-1, 3), axis=0))
    up = _snap_to_axis(_unit(up, (0.0, 1.0, 0.0)), tolerance_deg=45.0)
    if ant is None or right is None:
        # No segment pose: the lab axis most perpendicular to up faces the camera.
        right = np.eye(3)[int(np.argmin(np.abs(up)))]
        ant = np.cross(up, right)
    lateral = np.asarray(right, float) * (1.0 if kin.side == "right" else -1.0)
    lateral = _unit(lateral - (lateral @ up) * up, np.cross(up, (1.0, 0.0, 0.0)))
    ant = np.asarray(ant, float)
    ant = _unit(ant - (ant @ up) * up - (ant @ lateral) * lateral, np.cross(lateral, up))
    return up, ant, lateral


def _ligaments_of(joint, geometry):
    """Ligaments the joint model uses: hard ones, or soft ones with a non-zero weight."""
    names = [k for k in geometry["femur"] if k in geometry["tibia"]
             and not k.endswith(("_centre", "_contact"))]
    weights = getattr(joint, "weights", None)
    if isinstance(weights, dict):
        return [k for k in names if weights.get(k, 0.0) > 0.0]
    hard = getattr(joint, "hard_ligaments", None)
    if hard is not None:
        return [k for k in names if k in hard]
    return names
