"""The 3D scene: procedural bone meshes, an offscreen-rendered view that grab() shows."""

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt
from PySide6.QtGui import QImage

from app.panels import meshes

MAX_MESH_BYTES = 300 * 1024


def _array(img: QImage):
    """RGB pixels (h, w, 3) of a QImage."""
    img = img.convertToFormat(QImage.Format_RGB888)
    w, h, stride = img.width(), img.height(), img.bytesPerLine()
    buf = np.frombuffer(img.constBits(), np.uint8, count=stride * h).reshape(h, stride)
    return buf[:, : 3 * w].reshape(h, w, 3).astype(int)


def _structure(a):
    """Mean absolute horizontal colour change: ~0 for the vertical background gradient."""
    return float(np.abs(np.diff(a, axis=1)).mean())


def _bone_fraction(a):
    """Fraction of warm beige pixels (the bones; background and markers are cool)."""
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    return float(np.mean((r - b > 25) & (g - b > 10) & (r > 120)))


@pytest.fixture
def scene(qtbot, solved):
    from app.panels.scene3d import Scene3D

    panel = Scene3D(solved)
    qtbot.addWidget(panel)
    panel.resize(400, 300)
    panel.show()
    yield panel
    panel.shutdown()


# ----------------------------------------------------------------------------- meshes
@pytest.mark.parametrize("name", ["femur", "tibia"])
def test_mesh_files_small_closed_and_outward(name):
    from solver.resources import resource_path

    path = resource_path("meshes", f"{name}.vtp")
    assert path.is_file()
    assert len(path.read_bytes()) < MAX_MESH_BYTES
    points, tris = meshes.bone_arrays(name)
    assert 5000 < len(tris) < 40000
    assert meshes.signed_volume(points, tris) > 0  # closed, normals outwards
    # Roughly a real bone's volume (cm^3), not a blob or a shell.
    assert 200e-6 < meshes.signed_volume(points, tris) < 900e-6


def test_femur_looks_like_a_femur():
    p, _ = meshes.bone_arrays("femur")
    size = p.max(0) - p.min(0)
    assert 0.44 < size[1] < 0.49  # length, head top to condyles
    assert 0.07 < size[2] < 0.12  # epicondylar width
    assert 0.05 < size[0] < 0.08  # antero-posterior depth of the condyles
    # Two distal lobes (condyles) with the intercondylar notch between them.
    distal = p[p[:, 1] < -0.02]
    assert np.any(distal[:, 2] < -0.012) and np.any(distal[:, 2] > 0.014)
    assert not np.any(np.abs(distal[:, 2] - 0.0015) < 0.004)
    # The head is medial (-z) to the greater trochanter, at the top.
    top = p[p[:, 1] > 0.40]
    head = top[top[:, 2] < 0.02]
    troch = top[top[:, 2] > 0.04]
    assert head[:, 1].max() > troch[:, 1].max()
    # Head centre at (0, 0.42, 0): points near it at the head's radius.
    r = np.linalg.norm(p - [0.006, 0.42, 0.0], axis=1)
    assert 0.021 < np.percentile(r[r < 0.03], 50) < 0.026


def test_tibia_looks_like_a_tibia():
    p, _ = meshes.bone_arrays("tibia")
    size = p.max(0) - p.min(0)
    assert 0.40 < size[1] < 0.45
    assert 0.07 < size[2] < 0.11  # plateau (and fibula) width
    # Plateau much wider than the shaft's waist.
    plateau = p[p[:, 1] > -0.04]
    waist = p[(p[:, 1] < -0.24) & (p[:, 1] > -0.26) & (p[:, 2] < 0.02)]
    assert np.ptp(plateau[:, 2]) > 2.5 * np.ptp(waist[:, 2])
    # Concave compartments: the surface is lower at the mechanism's contact points than
    # 14 mm further out (medial compartment, towards the edge).
    c = np.array([-0.0021, -0.0286, -0.0191])
    d = np.hypot(p[:, 0] - c[0], p[:, 2] - c[2])
    top = p[:, 1] > -0.035
    centre = p[top & (d < 0.003), 1].max()
    ring = p[top & (d > 0.012) & (d < 0.016) & (p[:, 2] < c[2]), 1].max()
    assert centre < ring - 0.0005
    assert abs(centre - c[1]) < 0.0015
    # Tuberosity in front of the shaft below the plateau.
    front = p[(p[:, 1] < -0.06) & (p[:, 1] > -0.08), 0].max()
    assert front > 0.026
    # Malleolus below the ankle centre.
    assert p[:, 1].min() < -0.40


def test_bone_scaling_and_left_mirror():
    p_r, t_r = meshes.bone_points("tibia", 0.43, "right")
    p_l, t_l = meshes.bone_points("tibia", 0.43, "left")
    np.testing.assert_allclose(p_l, p_r * [1, 1, -1])
    assert meshes.signed_volume(p_l, t_l) > 0  # still wound outwards
    # The joint line stays put, the far end goes with the segment length.
    s = meshes.scale_for("tibia", 0.43)
    jl = meshes.BONES["tibia"].joint_line
    assert np.isclose(jl + s * (-0.40 - jl), -0.43)
    s = meshes.scale_for("femur", 0.40)
    assert np.isclose(jl + s * (0.42 - jl), 0.40)


# ----------------------------------------------------------------------------- the view
def test_renders_bones_and_follows_time(qtbot, scene, solved):
    grab = _array(scene.grab().toImage())
    assert grab.shape[0] >= 300 and grab.shape[1] >= 400
    rendered = _array(scene.image())
    # A blank view would be the vertical gradient only.
    assert _structure(rendered) > 1.0
    assert rendered.std(axis=(0, 1)).max() > 18  # the gradient alone: ~12
    assert _bone_fraction(rendered) > 0.01
    # grab() shows the 3D view, not a black or empty rectangle.
    assert _bone_fraction(grab) > 0.01
    assert grab.mean() > 100
    assert scene.code == "none"  # the first solved model, in display order
    assert scene.combo.count() == len(solved.runs)
    before = rendered
    solved.set_time(24)  # mid-stance: the knee is nearly extended
    after = _array(scene.image())
    changed = np.mean(np.abs(after - before).sum(axis=2) > 30)
    assert changed > 0.01
    assert scene.render_seconds < 2.0


def test_markers_only_before_results(qtbot, state):
    from app.panels.scene3d import Scene3D

    panel = Scene3D(state)
    qtbot.addWidget(panel)
    panel.resize(400, 300)
    panel.show()
    try:
        img = _array(panel.image())
        assert not panel.actors["femur"].GetVisibility()
        assert panel.actors["markers_thigh"].GetVisibility()
        assert _bone_fraction(img) < 0.002
        assert _structure(img) > 0.8  # the markers (a blank view: ~0.3)
        assert panel.combo.itemText(0) == "Markers only"
    finally:
        panel.shutdown()


def test_parallel_mechanism_shows_contacts_and_ligaments(qtbot, scene, solved):
    base = scene.renderer.GetActors().GetNumberOfItems()
    assert not any(k.startswith("mechanism_") for k in scene.actors)
    scene.combo.setCurrentIndex(scene.combo.findData("parallel"))
    scene.combo.activated.emit(scene.combo.currentIndex())
    assert scene.code == "parallel"
    names = {k for k in scene.actors if k.startswith("mechanism_")}
    assert {"mechanism_ligaments", "mechanism_sphere_medial", "mechanism_sphere_lateral",
            "mechanism_plane_medial", "mechanism_plane_lateral"} <= names
    assert scene.renderer.GetActors().GetNumberOfItems() == base + 5
    lig = scene.actors["mechanism_ligaments"].GetMapper().GetInput()
    assert lig.GetNumberOfLines() == 3  # ACL, PCL, MCL
    # Ligament ends are the femur and tibia attachment points in their frames.
    kin = solved.prepared.model.kinematics
    k = scene._solve_index[solved.time_index]
    x = solved.runs["parallel"].result.x[k]
    Rf, of = kin.femur_frame(x)
    g = solved.runs["parallel"].joint.scene_geometry(kin)
    np.testing.assert_allclose(lig.GetPoint(0), Rf @ g["femur"]["ACL"] + of, atol=1e-9)
    assert scene.actors["mechanism_ligaments"].GetVisibility()
    assert _bone_fraction(_array(scene.image())) > 0.01
    # R2017's soft variant also draws the LCL; a user's choice survives new results.
    scene.show_model("parallel_soft")
    lig = scene.actors["mechanism_ligaments"].GetMapper().GetInput()
    assert lig.GetNumberOfLines() == 4
    solved.sig_result.emit("none")
    assert scene.code == "parallel_soft"
    scene.show_model("hinge")
    assert not any(k.startswith("mechanism_") for k in scene.actors)
    assert scene.renderer.GetActors().GetNumberOfItems() == base


def test_mouse_rotates_zooms_and_pans(qtbot, scene):
    cam = scene.renderer.GetActiveCamera()
    img0 = _array(scene.image())
    pos0 = np.array(cam.GetPosition())
    qtbot.mousePress(scene, Qt.LeftButton, pos=QPoint(200, 150))
    qtbot.mouseMove(scene, QPoint(260, 150))
    qtbot.mouseRelease(scene, Qt.LeftButton, pos=QPoint(260, 150))
    assert np.linalg.norm(np.array(cam.GetPosition()) - pos0) > 0.1
    fp = np.array(cam.GetFocalPoint())
    dist = cam.GetDistance()
    scene.zoom(2.0)
    assert cam.GetDistance() == pytest.approx(dist / 2)
    scene.pan(30, 0)
    assert np.linalg.norm(np.array(cam.GetFocalPoint()) - fp) > 0.01
    assert np.mean(np.abs(_array(scene.image()) - img0).sum(axis=2) > 30) > 0.01
    scene.reset_camera()
    assert cam.GetDistance() == pytest.approx(1.6, rel=1e-6)


def test_save_png_larger(tmp_path, scene):
    path = tmp_path / "scene.png"
    assert scene.save_png(path, size=(640, 480))
    img = QImage(str(path))
    assert (img.width(), img.height()) == (640, 480)
    assert scene.width() == 400  # restored


def test_generator_writes_readable_meshes(tmp_path, monkeypatch):
    """regenerate()'s pipeline on a coarse grid: closed, outward, compact files."""
    real = meshes.build_bone
    monkeypatch.setattr(meshes, "build_bone",
                        lambda name: real(name, voxel=0.003, triangles=3000))
    out = meshes.regenerate(tmp_path)
    for name, (path, size, n) in out.items():
        assert path == tmp_path / f"{name}.vtp" and path.exists() and size < MAX_MESH_BYTES
        assert n == 3000
        points, tris = meshes._polydata_to_numpy(_read(path))
        assert meshes.signed_volume(points, tris) > 200e-6


def _read(path):
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    r = vtkXMLPolyDataReader()
    r.SetFileName(str(path))
    r.Update()
    return r.GetOutput()


def test_frames_selected_elsewhere_are_marked_in_the_3d_view(qtbot, solved):
    from app.panels.scene3d import Scene3D

    scene = Scene3D(solved)
    qtbot.addWidget(scene)
    solved.select_frames([3, 10, 20, 40])
    pts = scene._markers["selection"].points
    assert pts.GetNumberOfPoints() == 4 and scene.actors["selection"].GetVisibility()
    solved.select_frames([])
    assert not scene.actors["selection"].GetVisibility()


# ----------------------------------------------------------------------------- the camera
def _rotated(prepared, R):
    """The prepared trial with its markers in a lab turned by R (the model unchanged)."""
    import dataclasses

    return dataclasses.replace(prepared, markers=prepared.markers @ np.asarray(R).T)


#: Takes the demo lab's Z (its vertical) to Y: a Y-up lab.
Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def test_camera_up_is_the_labs_vertical_whether_z_up_or_y_up(qtbot, state):
    from app.panels.scene3d import Scene3D, camera_axes

    p = state.prepared
    up, ant, lateral = camera_axes(p)
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-12)  # the demo's lab is Z-up
    assert abs(up @ ant) < 1e-9 and abs(up @ lateral) < 1e-9 and abs(ant @ lateral) < 1e-9
    up_y, ant_y, lat_y = camera_axes(_rotated(p, Z_TO_Y))
    np.testing.assert_allclose(up_y, [0, 1, 0], atol=1e-12)
    # The view turns with the lab: the same side of the knee is seen.
    np.testing.assert_allclose(lat_y, Z_TO_Y @ lateral, atol=1e-6)
    np.testing.assert_allclose(ant_y, Z_TO_Y @ ant, atol=1e-6)
    for prepared, vertical in ((p, [0, 0, 1]), (_rotated(p, Z_TO_Y), [0, 1, 0])):
        state.prepared = prepared
        panel = Scene3D(state)
        qtbot.addWidget(panel)
        try:
            cam = panel.renderer.GetActiveCamera()
            assert np.array(cam.GetViewUp()) @ vertical > 0.95
            # Seen from the lateral side, a little from the front: not from above.
            d = np.array(cam.GetPosition()) - np.array(cam.GetFocalPoint())
            d /= np.linalg.norm(d)
            assert abs(d @ vertical) < 0.35 and d @ panel._axes[2] > 0.7
        finally:
            panel.shutdown()
    state.prepared = p


def test_camera_of_a_z_up_isb_lab_ottawa(shared_data):
    from app.panels.scene3d import camera_axes
    from solver.study.run import prepare
    from solver.study.study_file import Study

    p = prepare(Study.for_trial(str(shared_data / "isb_sta" / "dataSample_OTTAWA_walking.mat")))
    up, ant, lateral = camera_axes(p)
    np.testing.assert_allclose(up, [0, 0, 1], atol=1e-12)  # the leg stands, not lies down
    # The thigh markers are above the shank markers along the view's up.
    seg = p.model.marker_segment
    rise = np.nanmean(p.markers[:, seg == 0], axis=(0, 1)) - np.nanmean(p.markers[:, seg == 1],
                                                                        axis=(0, 1))
    assert rise @ up > 0.25


def test_the_legend_is_under_the_view_not_over_the_bones(qtbot, scene):
    scene.show_model("parallel")
    qtbot.wait(10)
    view = scene.view_rect()
    legend = scene.legend.geometry()
    assert scene.legend.isVisible() and "ligaments orange" in scene.legend.text()
    assert not view.intersects(legend) and legend.top() >= view.bottom()
    img = scene.image()
    assert img.height() == round(view.height() * scene.devicePixelRatioF())
    assert view.height() >= 0.7 * scene.height()
