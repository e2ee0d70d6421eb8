"""A rotatable 3D preview of one frame's markers, coloured by assignment.

Only skin markers are drawn: a trial's model outputs (a C3D file's angles, forces,
moments, powers, virtual points) are kept apart in ``Trial.outputs`` and never given
to the preview; its scale comes from the markers alone.

VTK renders offscreen and the widget paints the image (as the main 3D scene does), so
it works with or without a display; drag rotates, the wheel zooms.
"""

from __future__ import annotations

import numpy as np
import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL back end)
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage, QPainter
from PySide6.QtWidgets import QWidget
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkCommonCore import vtkPoints, vtkUnsignedCharArray
from vtkmodules.vtkCommonDataModel import vtkPolyData
from vtkmodules.vtkFiltersCore import vtkGlyph3D
from vtkmodules.vtkFiltersSources import vtkSphereSource
from vtkmodules.vtkRenderingCore import (
    vtkActor,
    vtkPolyDataMapper,
    vtkRenderer,
    vtkRenderWindow,
    vtkWindowToImageFilter,
)


class MarkerPreview3D(QWidget):
    """Markers as spheres; ``set_points`` then ``update_colours`` as the 2D preview."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setMinimumSize(300, 240)
        self.points = np.zeros((0, 3))
        self.labels = []
        self._drawn = []
        self._image = None
        self._drag = None
        self._rw = vtkRenderWindow()
        self._rw.SetOffScreenRendering(1)
        self.renderer = vtkRenderer()
        self.renderer.SetBackground(1.0, 1.0, 1.0)
        self._rw.AddRenderer(self.renderer)
        self._pts = vtkPoints()
        self._colours = vtkUnsignedCharArray()
        self._colours.SetNumberOfComponents(3)
        self._poly = vtkPolyData()
        self._poly.SetPoints(self._pts)
        self._poly.GetPointData().SetScalars(self._colours)
        self._sphere = vtkSphereSource()  # kept alive: sources must outlive consumers
        self._sphere.SetThetaResolution(14)
        self._sphere.SetPhiResolution(10)
        self._glyph = vtkGlyph3D()
        self._glyph.SetInputData(self._poly)
        self._glyph.SetSourceConnection(self._sphere.GetOutputPort())
        self._glyph.SetColorModeToColorByScalar()
        self._glyph.ScalingOff()
        mapper = vtkPolyDataMapper()
        mapper.SetInputConnection(self._glyph.GetOutputPort())
        self._actor = vtkActor()
        self._actor.SetMapper(mapper)
        self.renderer.AddActor(self._actor)
        self._w2i = vtkWindowToImageFilter()
        self._w2i.SetInput(self._rw)
        self._w2i.SetInputBufferTypeToRGB()
        self._w2i.ReadFrontBufferOff()

    def set_points(self, points, labels):
        """Markers of one frame (m, 3) and their labels (the trial's markers only)."""
        self.points = np.asarray(points, float).reshape(-1, 3)
        self.labels = list(labels)
        ok = self.points[np.all(np.isfinite(self.points), axis=1)]
        size = float(np.ptp(ok, axis=0).max()) if len(ok) > 1 else 0.1
        self._sphere.SetRadius(max(size, 1e-3) / 60.0)

    def update_colours(self, assignment, landmarks, selected=()):
        from .marker_set_dialog import COLOURS

        ok = np.all(np.isfinite(self.points), axis=1)
        self._pts.SetNumberOfPoints(int(ok.sum()))
        self._colours.SetNumberOfTuples(int(ok.sum()))
        marked = set(selected) | {lab for lab in landmarks.values() if lab}
        self._drawn = [self.labels[j] for j in np.flatnonzero(ok)]
        for k, j in enumerate(np.flatnonzero(ok)):
            self._pts.SetPoint(k, *self.points[j])
            lab = self.labels[j]
            rgb = (0, 0, 0) if lab in marked else COLOURS[assignment.get(lab, "ignore")]
            self._colours.SetTuple3(k, *rgb)
        self._pts.Modified()
        self._colours.Modified()
        self._poly.Modified()
        self.renderer.ResetCamera()
        self.render_now()

    def drawn_labels(self):
        """Labels of the points drawn (visible in the frame), in order."""
        return list(self._drawn)

    def render_now(self):
        w, h = max(self.width(), 2), max(self.height(), 2)
        self._rw.SetSize(w, h)
        self._rw.Render()
        self._w2i.Modified()
        self._w2i.Update()
        out = self._w2i.GetOutput()
        nx, ny, _ = out.GetDimensions()
        a = vtk_to_numpy(out.GetPointData().GetScalars()).reshape(ny, nx, 3)[::-1].copy()
        self._image = QImage(a.data, nx, ny, 3 * nx, QImage.Format_RGB888).copy()
        self.update()

    def image(self):
        return self._image

    def paintEvent(self, event):  # noqa: N802 - Qt naming
        p = QPainter(self)
        if self._image is not None:
            p.drawImage(self.rect(), self._image)
        else:
            p.fillRect(self.rect(), Qt.white)
        p.end()

    def resizeEvent(self, event):  # noqa: N802
        super().resizeEvent(event)
        if len(self.points):
            self.render_now()

    def mousePressEvent(self, event):  # noqa: N802
        self._drag = event.position()

    def mouseMoveEvent(self, event):  # noqa: N802
        if self._drag is not None:
            d = event.position() - self._drag
            self._drag = event.position()
            cam = self.renderer.GetActiveCamera()
            cam.Azimuth(-0.5 * d.x())
            cam.Elevation(0.5 * d.y())
            cam.OrthogonalizeViewUp()
            self.render_now()

    def mouseReleaseEvent(self, event):  # noqa: N802
        self._drag = None

    def wheelEvent(self, event):  # noqa: N802
        self.renderer.GetActiveCamera().Zoom(1.1 if event.angleDelta().y() > 0 else 1 / 1.1)
        self.render_now()

    def shutdown(self):
        self._rw.Finalize()
