"""The stiffness matrix editor, driven like a user would (pytest-qt)."""

import json

import numpy as np
import pytest
from PySide6.QtCore import Qt


@pytest.fixture
def editor(qtbot, state):
    from app.panels.stiffness_editor import StiffnessEditor

    w = StiffnessEditor(state)
    qtbot.addWidget(w)
    w.show()
    return w


@pytest.fixture
def solved_editor(qtbot, solved):
    from app.panels.stiffness_editor import StiffnessEditor

    w = StiffnessEditor(solved)
    qtbot.addWidget(w)
    w.show()
    return w


def type_in(qtbot, editor, i, j, text):
    """Double-click a cell, type over it, press Enter (as a user does)."""
    from PySide6.QtWidgets import QAbstractItemView

    table = editor.table
    table.setCurrentCell(i, j)
    table.editItem(table.item(i, j))
    cell_editor = table.indexWidget(table.currentIndex())
    assert cell_editor is not None, "the cell editor did not open"
    cell_editor.selectAll()
    qtbot.keyClicks(cell_editor, text)
    qtbot.keyClick(cell_editor, Qt.Key_Return)
    # The delegate commits the data on a queued call.
    qtbot.waitUntil(lambda: table.state() != QAbstractItemView.EditingState, timeout=2000)


def provenance_colour(item):
    return item.background().color().name()


def test_editing_one_triangle_mirrors_the_other_and_marks_it_user(qtbot, editor, state):
    from app.panels.stiffness_editor import PROVENANCE_COLOURS

    type_in(qtbot, editor, 1, 2, "400")
    S = state.stiffness()
    assert S.values[1, 2] == S.values[2, 1] == 400.0
    assert S.provenance[1, 2] == S.provenance[2, 1] == "user"
    mirror = editor.table.item(2, 1)
    assert mirror.text() == "400"
    assert mirror.data(Qt.UserRole) == "user"
    assert provenance_colour(mirror) == PROVENANCE_COLOURS["user"]
    assert "set by the user" in editor.name_label.text()


def test_the_three_assumed_coefficients_are_shown_as_assumed(editor):
    from app.panels.stiffness_editor import PROVENANCE_COLOURS

    assumed = {(i, j) for i in range(6) for j in range(6)
               if editor.table.item(i, j).data(Qt.UserRole) == "assumed"}
    assert assumed == {(4, 4), (4, 5), (5, 4), (5, 5)}  # AP-AP, AP-PD (and mirror), PD-PD
    for i, j in assumed:
        assert provenance_colour(editor.table.item(i, j)) == PROVENANCE_COLOURS["assumed"]
    assert editor.table.item(1, 1).data(Qt.UserRole) == "published"
    assert editor.findChild(type(editor.spd_label), "legend_assumed").text() == "assumed"
    assert "positive definite, smallest eigenvalue 0.303" in editor.spd_label.text()


def test_ef_row_and_column_are_marked_unused(editor):
    assert "EF" in editor.table.horizontalHeaderItem(0).text()
    assert "Not used" in editor.table.item(0, 3).toolTip()
    assert "Not used" in editor.table.item(2, 0).toolTip()
    assert "Not used" not in editor.table.item(2, 3).toolTip()


def test_a_non_spd_entry_is_shown_and_the_elastic_model_is_not_rerun(qtbot, solved_editor,
                                                                       solved):
    before = solved.runs["elastic"]
    messages = []
    solved.sig_message.connect(lambda level, text: messages.append(text))
    type_in(qtbot, solved_editor, 4, 4, "-50")
    assert "NOT positive definite" in solved_editor.spd_label.text()
    assert "will not run" in solved_editor.spd_label.text()
    assert solved_editor.reason_label.text() == messages[-1]  # the state's refusal, shown
    assert "not positive definite" in messages[-1]
    qtbot.wait(200)  # longer than the state's debounce
    assert not solved.runner.is_running("solve:elastic")
    assert solved.runs["elastic"] is before

    # Nearest SPD restores a usable matrix, and the elastic model runs again.
    with qtbot.waitSignal(solved.sig_result, timeout=30000,
                          check_params_cb=lambda code: code == "elastic"):
        qtbot.mouseClick(solved_editor.nearest_button, Qt.LeftButton)
    assert solved.stiffness().is_spd()
    assert "positive definite, smallest eigenvalue" in solved_editor.spd_label.text()
    assert "NOT" not in solved_editor.spd_label.text()
    assert solved.runs["elastic"] is not before


def test_undo_restores_the_previous_value_and_redo_reapplies(qtbot, editor, state):
    type_in(qtbot, editor, 3, 3, "7.5")
    assert state.stiffness().values[3, 3] == 7.5
    qtbot.mouseClick(editor.undo_button, Qt.LeftButton)
    assert state.stiffness().values[3, 3] == pytest.approx(3.895)
    assert state.stiffness().provenance[3, 3] == "published"
    assert editor.table.item(3, 3).text() == "3.895"
    qtbot.mouseClick(editor.redo_button, Qt.LeftButton)
    assert editor.table.item(3, 3).text() == "7.5"


def test_non_numeric_cell_input_is_refused(qtbot, editor, state):
    before = state.stiffness().values.copy()
    type_in(qtbot, editor, 2, 3, "abc")
    assert editor.table.item(2, 3).text() == "10.36"
    assert "not a number" in editor.message.text()
    np.testing.assert_array_equal(state.stiffness().values, before)


def test_preset_restores_r2016(qtbot, editor, state):
    from solver.stiffness import StiffnessMatrix

    type_in(qtbot, editor, 1, 1, "1")
    editor.preset_button.click()
    np.testing.assert_array_equal(state.stiffness().values, StiffnessMatrix.r2016().values)
    assert editor.table.item(1, 1).data(Qt.UserRole) == "published"


def test_export_import_round_trip(qtbot, tmp_path, editor, state):
    type_in(qtbot, editor, 1, 3, "123.5")
    S = state.stiffness()
    path = tmp_path / "stiffness.json"
    assert editor.export_file(path)
    d = json.loads(path.read_text())
    assert d["upper_triangle"][1][2] == 123.5  # upper triangle row AA, column LM
    assert d["provenance_upper_triangle"][4] == ["assumed", "assumed"]
    editor.preset_button.click()
    assert state.stiffness().values[1, 3] != 123.5
    assert editor.import_file(path)
    T = state.stiffness()
    np.testing.assert_array_equal(T.values, S.values)
    assert (T.provenance == S.provenance).all()
    assert editor.table.item(3, 1).data(Qt.UserRole) == "user"


@pytest.mark.parametrize("content, expected", [
    ("{not json", "not a JSON file"),
    ('{"name": "x"}', "no \"upper_triangle\""),
    ('{"upper_triangle": [[1, 2], [3]]}', "must be a list of 6 rows"),
    ('{"upper_triangle": [[1,0,0,0,0,0],[1,0,0,0,0],[1,0,0,0],[1,0,0],[1,0],["a"]]}',
     "is not a number"),
    ('{"upper_triangle": [[1,0,0,0,0,0],[1,0,0,0,0],[1,0,0,0],[1,0,0],[1,0],[1]],'
     ' "provenance_upper_triangle": [["x"]]}', "must be a list of 6 rows"),
])
def test_bad_files_are_refused_with_a_message(tmp_path, editor, state, content, expected):
    before = state.stiffness().values.copy()
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert not editor.import_file(path)
    assert "Import refused" in editor.message.text()
    assert expected in editor.message.text()
    assert "Traceback" not in editor.message.text()
    np.testing.assert_array_equal(state.stiffness().values, before)
    assert not editor.import_file(tmp_path / "missing.json")
    assert "not found" in editor.message.text()


def test_an_imported_non_spd_matrix_is_applied_but_flagged(tmp_path, editor, state):
    S = state.stiffness().with_value(5, 5, -10.0)
    from app.panels.stiffness_editor import write_stiffness_file

    write_stiffness_file(tmp_path / "neg.json", S)
    assert editor.import_file(tmp_path / "neg.json")
    assert "NOT positive definite" in editor.message.text()
    assert "NOT positive definite" in editor.spd_label.text()
