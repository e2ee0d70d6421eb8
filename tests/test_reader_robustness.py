"""Every trial reader refuses bad input with one clear TrialError, and reads what KneeMKO writes.

Regression tests for the readers (C3D, ISB .mat/.xml, TRC, pose CSV, load_trial) and
validate_for_mko: long C3D files, non-regular paths, decompression and entity bombs,
BOM/CRLF CSV, non-physical values, swapped thigh/shank markers.
"""

import os
import signal
import socket
import struct
import zlib
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest
import scipy.io

from solver.trials import isb_sta
from solver.trials.c3d import read_c3d, write_c3d
from solver.trials.conditioning import crop_events, crop_frames, fill_gaps, lowpass
from solver.trials.isb_sta import load_isb_sta
from solver.trials.load import load_trial
from solver.trials.poses_csv import read_poses_csv
from solver.trials.trc import read_trc
from solver.trials.trial import Trial, TrialError
from solver.trials.validate import validate_for_mko


@contextmanager
def deadline(seconds):
    """Fail (instead of hanging the suite) when the block takes longer than ``seconds``."""
    def _fail(*_):
        raise TimeoutError(f"took longer than {seconds} s (a reader blocked)")

    old = signal.signal(signal.SIGALRM, _fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# ------------------------------------------------------------------ long C3D files
def test_c3d_with_70000_frames_reads_back_every_frame(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.0, 1.0, (70000, 2, 3))
    pts[69999, 1] = np.nan  # a gap in the last frame, beyond the 16-bit count
    path = tmp_path / "long.c3d"
    write_c3d(path, ["A", "B"], pts, 100.0)
    c = read_c3d(path)
    assert c.points.shape == (70000, 2, 3)
    assert np.allclose(c.points, pts, atol=1e-6, equal_nan=True)  # float32 in mm
    assert np.isnan(c.points[69999, 1]).all() and np.isfinite(c.points[69999, 0]).all()
    assert c.first_frame == 1
    assert np.allclose(c.time, np.arange(70000) / 100.0)
    assert any("70000 frames" in w for w in c.warnings)


def test_c3d_long_file_counted_by_trial_fields_only_as_vicon_writes_it(tmp_path):
    import ezc3d
    from ezc3d import ezc3d as swig

    frames = 66000
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([50.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A"]
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    data = np.ones((4, 1, frames))
    data[:3] = 1.0 + np.arange(frames)
    c["data"]["points"] = data
    for name, (lo, hi) in (("ACTUAL_START_FIELD", (1, 0)),
                           ("ACTUAL_END_FIELD", (frames & 0xFFFF, frames >> 16))):
        c.add_parameter("TRIAL", name, [float(lo), float(hi)])
        c["parameters"]["TRIAL"][name]["type"] = swig.INT
        c["parameters"]["TRIAL"][name]["value"] = np.array([lo, hi])
    c.write(str(tmp_path / "vicon_style.c3d"))
    content = read_c3d(tmp_path / "vicon_style.c3d")
    assert content.n_frames == frames
    assert np.allclose(content.points[:, 0, 0], (1.0 + np.arange(frames)) * 1e-3)
    assert any("TRIAL:ACTUAL_START_FIELD" in w for w in content.warnings)


def test_c3d_first_frame_beyond_the_header_word(tmp_path):
    pts = np.full((50, 1, 3), 0.25)
    write_c3d(tmp_path / "late.c3d", ["A"], pts, 200.0, first_frame=70001)
    c = read_c3d(tmp_path / "late.c3d")
    assert c.first_frame == 70001
    assert c.time[0] == pytest.approx(70000 / 200.0)


def test_c3d_capped_by_another_writer_is_reported(tmp_path):
    import ezc3d

    frames = 65600
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([100.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A"]
    data = np.ones((4, 1, frames))
    data[:3] = 1.0 + np.arange(frames)
    c["data"]["points"] = data
    c.write(str(tmp_path / "capped.c3d"))  # ezc3d writes every frame, counts 65535
    content = read_c3d(tmp_path / "capped.c3d")
    assert content.n_frames == 65535
    assert any("only the first 65535 frames were read" in w for w in content.warnings)


def test_raw_point_reader_agrees_with_ezc3d_on_other_writers_files(shared_data):
    # The long-file path reads the data section itself: its layout must match ezc3d's.
    import ezc3d

    from solver.trials import c3d_worker

    checked = 0
    for path in sorted((shared_data / "c3d").glob("*/*.[cC]3[dD]")):
        if path.name == "Sample28_dynamic.C3D":
            continue  # ezc3d itself misreads it (next test)
        try:
            c = ezc3d.c3d(str(path))
        except RuntimeError:
            continue  # SGI/MIPS: refused before this path is reached
        short = np.asarray(c["data"]["points"])[:3].transpose(2, 1, 0)
        scale = c3d_worker._param(c["parameters"], "POINT", "SCALE") or [-1.0]
        raw = c3d_worker.read_points_raw(str(path), short.shape[1], short.shape[0], scale[0])
        both = np.isfinite(raw) & np.isfinite(short)
        assert raw.shape == short.shape, path.name
        assert np.allclose(raw[both], short[both], rtol=1e-6, atol=1e-6), path.name
        checked += 1
    assert checked >= 10


def test_c3d_whose_analog_parameters_contradict_the_header_reads_real_trajectories(
        shared_data):
    # BTS sample: ANALOG:USED = 0 but the header and the data carry 6 analog samples a
    # frame; ezc3d then reads every frame after the first shifted (steps of ~1.2 m).
    c = read_c3d(shared_data / "c3d" / "c3d_org" / "Sample28_dynamic.C3D")
    step = np.linalg.norm(np.diff(c.points, axis=0), axis=2)
    assert np.nanmedian(step) < 0.05  # metres per frame at 100 Hz: a walking marker
    assert any("header's layout" in w for w in c.warnings)


# ------------------------------------------------------- paths that are not files
def _readers():
    return {"c3d": read_c3d, "mat": load_isb_sta, "xml": load_isb_sta, "trc": read_trc,
            "csv": read_poses_csv, "load_trial": load_trial}


@pytest.mark.parametrize("reader", list(_readers()))
def test_a_folder_is_refused_by_every_reader(tmp_path, reader):
    folder = tmp_path / f"trial.{'c3d' if reader == 'load_trial' else reader}"
    folder.mkdir()
    with deadline(20), pytest.raises(TrialError, match="not a file .*found a folder"):
        _readers()[reader](folder)


@pytest.mark.parametrize("reader", list(_readers()))
def test_a_fifo_is_refused_without_blocking(tmp_path, reader):
    fifo = tmp_path / f"pipe.{'trc' if reader == 'load_trial' else reader}"
    os.mkfifo(fifo)
    with deadline(20), pytest.raises(TrialError, match="named pipe"):
        _readers()[reader](fifo)


@pytest.mark.parametrize("reader", list(_readers()))
def test_dev_zero_is_refused_at_once(tmp_path, reader):
    link = tmp_path / f"zero.{'mat' if reader == 'load_trial' else reader}"
    link.symlink_to("/dev/zero")
    with deadline(20), pytest.raises(TrialError, match="a device"):
        _readers()[reader](link)
    with deadline(20), pytest.raises(TrialError, match="a device"):
        _readers()[reader]("/dev/zero")


def test_a_socket_is_refused(tmp_path):
    path = tmp_path / "s.c3d"
    with socket.socket(socket.AF_UNIX) as s:
        s.bind(str(path))
        with deadline(20), pytest.raises(TrialError, match="a socket"):
            load_trial(path)


@pytest.mark.parametrize("reader", list(_readers()))
def test_a_huge_file_is_refused_before_reading(tmp_path, reader):
    path = tmp_path / f"huge.{'csv' if reader == 'load_trial' else reader}"
    with open(path, "wb") as fh:
        fh.truncate(3 * 1024**3)  # sparse: 3 GB announced, nothing on disk
    with deadline(20), pytest.raises(TrialError, match="MB are not read"):
        _readers()[reader](path)


# ------------------------------------------------------------ ISB bombs and values
def _write_mat_bomb(path, n_doubles):
    """A MATLAB v5 file whose one compressed variable inflates to n_doubles zeros.

    Written as repeated independent deflate blocks, so a 4 GB variable takes a few MB
    and about a second to make.
    """
    sub = (struct.pack("<IIII", 6, 8, 6, 0) + struct.pack("<IIii", 5, 8, n_doubles, 1)
           + struct.pack("<HH", 1, 1) + b"x\0\0\0" + struct.pack("<II", 9, 8 * n_doubles))
    first = struct.pack("<II", 14, len(sub) + 8 * n_doubles) + sub
    chunk = bytes(1 << 20)
    n_chunks, rest = divmod(8 * n_doubles, len(chunk))

    def block(data):
        c = zlib.compressobj(9, zlib.DEFLATED, -15)
        return c.compress(data) + c.flush(zlib.Z_FULL_FLUSH)

    adler = zlib.adler32(first)
    for _ in range(n_chunks):
        adler = zlib.adler32(chunk, adler)
    adler = zlib.adler32(chunk[:rest], adler)
    body = (b"\x78\x9c" + block(first) + block(chunk) * n_chunks + block(chunk[:rest])
            + zlib.compressobj(9, zlib.DEFLATED, -15).flush() + struct.pack(">I", adler))
    head = (b"MATLAB 5.0 MAT-file".ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100)
            + b"IM")
    path.write_bytes(head + struct.pack("<II", 15, len(body)) + body)


def test_mat_decompression_bomb_is_refused_without_the_memory(tmp_path):
    import resource

    small = tmp_path / "small.mat"
    _write_mat_bomb(small, 10)
    assert scipy.io.loadmat(small)["x"].shape == (10, 1)  # the generator makes valid files
    bomb = tmp_path / "bomb.mat"
    _write_mat_bomb(bomb, 500_000_000)  # 4 GB of zeros in about 4 MB
    assert bomb.stat().st_size < 8e6
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with deadline(60), pytest.raises(TrialError, match="more than 64 MB of data once "
                                                       "decompressed") as err:
        load_isb_sta(bomb)
    assert err.value.file == str(bomb)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 200


def test_mat_cell_declaring_millions_of_empty_elements_is_refused(tmp_path):
    # 180 bytes declaring a 4000 x 4000 cell: scipy allocates the object array first
    # (40000 x 40000: 12 GB) before finding that no element follows.
    sub = (struct.pack("<IIII", 6, 8, 1, 0) + struct.pack("<IIii", 5, 8, 4000, 4000)
           + struct.pack("<HH", 1, 1) + b"c\0\0\0")
    head = (b"MATLAB 5.0 MAT-file".ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100)
            + b"IM")
    path = tmp_path / "cell.mat"
    path.write_bytes(head + struct.pack("<II", 14, len(sub)) + sub)
    with deadline(20), pytest.raises(TrialError, match="holds or declares more than 64 MB"):
        load_isb_sta(path)


def test_mat_element_declaring_more_bytes_than_it_holds_is_refused(tmp_path):
    # One flipped size word in an array's name element (found by the input fuzz:
    # isb_mat:106): scipy allocates the 3.9 GB it declares before reading it.
    name = struct.pack("<II", 1, 3_858_759_692) + b"x\0\0\0\0\0\0\0"
    sub = (struct.pack("<IIII", 6, 8, 6, 0) + struct.pack("<IIii", 5, 8, 1, 1) + name
           + struct.pack("<II", 9, 8) + struct.pack("<d", 1.0))
    head = (b"MATLAB 5.0 MAT-file".ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100)
            + b"IM")
    path = tmp_path / "name.mat"
    path.write_bytes(head + struct.pack("<II", 14, len(sub)) + sub)
    with deadline(20), pytest.raises(TrialError, match="declares 3,858,759,692 bytes") as err:
        load_isb_sta(path)
    assert err.value.file == str(path)


def test_every_mat_is_loaded_first_in_the_guarded_child_once(shared_data, tmp_path,
                                                              monkeypatch):
    # scipy's loadmat segfaults on some corrupted files (fuzz isb_mat:43:7): no .mat
    # reaches it in this process before a child has loaded it; once per content.
    import shutil

    from solver.trials import c3d_worker

    calls = []
    real = c3d_worker.run_batch
    monkeypatch.setattr(c3d_worker, "run_batch", lambda *a, **k: calls.append(a) or real(*a, **k))
    path = tmp_path / "trial.mat"
    shutil.copyfile(shared_data / "isb_sta" / "dataSample_NTU_walking.mat", path)
    load_isb_sta(path)
    load_isb_sta(path)
    assert len(calls) == 1 and calls[0][0][0][2] == "mat"
    path.write_bytes(path.read_bytes() + bytes(8))  # another content: probed again
    try:
        load_isb_sta(path)
    except TrialError:
        pass
    assert len(calls) == 2


def test_mat_whose_size_cannot_be_read_is_loaded_first_in_the_guarded_child(tmp_path,
                                                                           monkeypatch):
    import resource

    monkeypatch.setattr(isb_sta, "mat_v5_content_bytes", lambda path, stop=None: None)
    bomb = tmp_path / "bomb.mat"
    _write_mat_bomb(bomb, 500_000_000)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with deadline(60), pytest.raises(TrialError, match="more data than can be held"):
        load_isb_sta(bomb)
    assert (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024 < 200
    monkeypatch.setattr(isb_sta, "MAX_MAT_CONTENT", 1_000_000)
    big = tmp_path / "big.mat"
    _write_mat_bomb(big, 500_000)  # 4 MB decompressed: loads in the child, then refused
    with pytest.raises(TrialError, match="4 MB of data once decompressed"):
        load_isb_sta(big)


def test_xml_entity_expansion_is_refused(tmp_path):
    lol = "".join(f'<!ENTITY l{k} "{f"&l{k - 1};" * 10 if k else "lol"}">'
                  for k in range(10))
    path = tmp_path / "laughs.xml"
    path.write_text(f'<?xml version="1.0"?><!DOCTYPE data [{lol}]><data><info>&l9;</info>'
                    "</data>")
    with deadline(20), pytest.raises(TrialError, match="DOCTYPE.*not read"):
        load_isb_sta(path)


def test_xml_nested_deeper_than_python_recursion_is_refused(tmp_path):
    path = tmp_path / "deep.xml"
    path.write_text("<data>" + "<a>" * 5000 + "1" + "</a>" * 5000 + "</data>")
    with pytest.raises(TrialError, match="nested too deeply"):
        load_isb_sta(path)


def _isb_dict(frames=20, rate="100 Hz", origin_mm=0.0):
    """A minimal ISB STA struct: thigh and shank, identity rotations, two markers each."""
    t = np.linspace(0.0, 1.0, frames)
    eye = np.tile(np.eye(3).ravel(), (frames, 1))
    seg = {}
    for k, name in enumerate(("R_thigh", "R_shank")):
        gta = np.column_stack([t * 100.0, np.zeros(frames), np.full(frames, 400.0 * k)])
        gta[3, 0] = gta[3, 0] + origin_mm
        seg[name] = {"gRa": eye, "gta": gta,
                     "mrk": {f"M0{j}": np.tile([50.0 * j, 10.0, 0.0], (frames, 1))
                             for j in (1, 2, 3)}}
    return {"info": {"sampling_frequency": rate}, "subj01": {"trial01": seg}}


def test_isb_non_physical_origin_and_rate_are_refused(tmp_path):
    ok = tmp_path / "ok.mat"
    scipy.io.savemat(ok, {"data": _isb_dict()})
    assert load_isb_sta(ok).n_frames == 20
    bad = tmp_path / "origin.mat"
    scipy.io.savemat(bad, {"data": _isb_dict(origin_mm=1e308)})
    with pytest.raises(TrialError, match=r"R_thigh\.gta\]: .*not physical"):
        load_isb_sta(bad)
    fast = tmp_path / "rate.mat"
    scipy.io.savemat(fast, {"data": _isb_dict(rate="3e38 Hz")})
    with pytest.raises(TrialError, match=r"sampling_frequency\]: .*3e\+38"):
        load_isb_sta(fast)


# ------------------------------------------------------------------------ pose CSV
_CSV_HEAD = "time_s,segment,qw,qx,qy,qz,origin_x_mm,origin_y_mm,origin_z_mm"


def _csv(path, rows, bom=False, crlf=False):
    text = "\n".join([_CSV_HEAD] + rows) + "\n"
    if crlf:
        text = text.replace("\n", "\r\n")
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    return path


def _rows(q="1,0,0,0", times=(0.0, 0.01, 0.02), origin="1,2,3", segments=("thigh", "shank")):
    return [f"{t!r},{s},{q},{origin}" for t in times for s in segments]


def test_pose_csv_with_bom_and_crlf_as_excel_writes_it(tmp_path):
    poses = read_poses_csv(_csv(tmp_path / "excel.csv", _rows(), bom=True, crlf=True))
    assert np.allclose(poses.time, [0.0, 0.01, 0.02])
    assert np.allclose(poses.origin["shank"], [[0.001, 0.002, 0.003]] * 3)
    assert np.allclose(poses.rotation["thigh"], np.eye(3))


@pytest.mark.parametrize("rows, field, message", [
    (_rows(segments=("thigh",)), "segment", "only thigh rows; expected rows for both"),
    (_rows(segments=("shank",)), "segment", "only shank rows"),
    (_rows(q="0,0,0,0"), "thigh qw,qx,qy,qz", "not unit quaternions"),
    (_rows(q="2,0,0,0"), "thigh qw,qx,qy,qz", "norm 2"),
    (_rows(times=(0.0, float("nan"), 0.02)), "time_s (thigh rows)", "nan"),
    (_rows(times=(0.0, 0.02, 0.01)), "time_s (thigh rows)", "must increase"),
    (_rows(times=(0.0, 1e-39, 2e-39)), "time_s (thigh rows)", "sampling rate"),
    (_rows(origin="1e308,0,0"), "thigh origin_*_mm", "not physical"),
])
def test_pose_csv_bad_values_are_refused(tmp_path, rows, field, message):
    path = _csv(tmp_path / "poses.csv", rows)
    with pytest.raises(TrialError, match=message) as err:
        read_poses_csv(path)
    assert err.value.field == field and err.value.file == str(path)


def test_pose_csv_writer_refuses_what_the_reader_would(tmp_path):
    from solver.trials.poses_csv import write_poses_csv
    from solver.trials.trial import ReferencePoses

    t = np.arange(3) / 100.0
    R, o = np.tile(np.eye(3), (3, 1, 1)), np.zeros((3, 3))
    one = ReferencePoses(t, {"thigh": R}, {"thigh": o})
    with pytest.raises(TrialError, match="no shank pose"):
        write_poses_csv(tmp_path / "one.csv", one)
    far = ReferencePoses(t, {"thigh": R, "shank": R}, {"thigh": o, "shank": o + 1e300})
    with pytest.raises(TrialError, match="not physical"):
        write_poses_csv(tmp_path / "far.csv", far)
    assert list(tmp_path.iterdir()) == []
    both = ReferencePoses(t, {"thigh": R, "shank": R}, {"thigh": o, "shank": o + 0.1})
    write_poses_csv(tmp_path / "ok.csv", both)
    back = read_poses_csv(tmp_path / "ok.csv")
    assert np.array_equal(back.time, t) and np.allclose(back.origin["shank"], 0.1)


# ----------------------------------------------------------------------------- TRC
def _trc(path, labels, rows, rate="100"):
    head = ["PathFileType\t4\t(X/Y/Z)\tx.trc",
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits",
            f"{rate}\t{rate}\t{len(rows)}\t{len(labels)}\tmm",
            "Frame#\tTime\t" + "\t\t\t".join(labels),
            "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, len(labels) + 1))]
    path.write_text("\n".join(head + ["\t".join(str(v) for v in r) for r in rows]) + "\n")
    return path


def _trc_rows(n=5, dt=0.01, value=1.0):
    return [[i + 1, i * dt] + [value + i] * 6 for i in range(n)]


def test_trc_duplicate_labels_are_renamed_like_c3d(tmp_path):
    trial = read_trc(_trc(tmp_path / "dup.trc", ["KNE", "KNE"], _trc_rows()))
    assert trial.labels == ("KNE", "KNE#2")
    assert any("duplicate marker label 'KNE'" in w for w in trial.provenance.warnings)


@pytest.mark.parametrize("rows, rate, field, message", [
    (_trc_rows(), "3e38", "DataRate", "sampling rate"),
    ([[1, 0.0] + [1.0] * 6, [2, float("nan")] + [1.0] * 6], "100", "Time", "nan"),
    ([[1, 0.0] + [1.0] * 6, [2, 0.0] + [1.0] * 6], "100", "Time", "must increase"),
    (_trc_rows(value=1e308), "100", "marker data", "not physical"),
])
def test_trc_bad_values_are_refused(tmp_path, rows, rate, field, message):
    path = _trc(tmp_path / "bad.trc", ["A", "B"], rows, rate)
    with pytest.raises(TrialError, match=message) as err:
        read_trc(path)
    assert err.value.field == field


def test_c3d_absurd_rate_and_positions_are_refused(tmp_path):
    import ezc3d

    pts = np.zeros((10, 1, 3)) + 0.5
    with pytest.raises(TrialError, match="rate"):  # KneeMKO does not write what it refuses
        write_c3d(tmp_path / "fast.c3d", ["A"], pts, 3e38)
    c = ezc3d.c3d()  # another writer does
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([3e38])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A"]
    c["data"]["points"] = np.ones((4, 1, 10))
    c.write(str(tmp_path / "fast.c3d"))
    with pytest.raises(TrialError, match=r"POINT:RATE\]: .*sampling rate"):
        read_c3d(tmp_path / "fast.c3d")
    pts[4, 0, 1] = 1e27  # 1e30 mm: float32 holds it, no lab does
    write_c3d(tmp_path / "far.c3d", ["A"], pts, 100.0)
    with pytest.raises(TrialError, match=r"POINT:DATA\]: .*not physical.*marker A"):
        read_c3d(tmp_path / "far.c3d")


# ------------------------------------------------------------------------ validate
def test_validate_refuses_bad_time_from_any_source():
    t = Trial(np.zeros((3, 0, 3)), (), [0.0, np.inf, 2.0])
    with pytest.raises(TrialError, match="time stamp 2 is inf"):
        validate_for_mko(t)


def test_swapped_thigh_and_shank_markers_are_refused(shared_data):
    trial = load_isb_sta(shared_data / "isb_sta" / "dataSample_OTTAWA_walking.mat")
    assert not any("wrong segment" in w for w in validate_for_mko(trial))
    swapped = {lab: "shank" if s == "thigh" else "thigh" for lab, s in trial.segment_of.items()}
    with pytest.raises(TrialError, match="thigh and shank markers look swapped"):
        validate_for_mko(replace(trial, segment_of=swapped))
    one = dict(trial.segment_of, thigh_M01="shank")  # a single misassigned marker: a warning
    notes = validate_for_mko(replace(trial, segment_of=one))
    assert any("thigh_M01 (shank) may be assigned to the wrong segment" in w for w in notes)


def test_swapped_markers_detected_from_knee_and_ankle_landmarks():
    frames = 30
    # Ankle at 0, knee at 0.45 m up the leg; thigh markers above, shank markers between.
    base = {"LM": [0.03, 0, 0.0], "MM": [-0.03, 0, 0.0], "LE": [0.05, 0, 0.45],
            "ME": [-0.05, 0, 0.45], "T1": [0.06, 0, 0.6], "T2": [0.07, 0.02, 0.7],
            "T3": [0.06, -0.02, 0.8], "S1": [0.05, 0, 0.1], "S2": [0.05, 0.02, 0.2],
            "S3": [0.05, -0.02, 0.3]}
    labels = tuple(base)
    wobble = np.linspace(0, 0.01, frames)[:, None, None]
    markers = np.array([base[lab] for lab in labels])[None] + wobble
    seg = {lab: "thigh" if lab[0] == "T" else "shank" for lab in labels if lab[0] in "TS"}
    trial = Trial(markers, labels, np.arange(frames) / 100.0, segment_of=seg)
    roles = {"lateral_malleolus": "LM", "medial_malleolus": "MM",
             "lateral_epicondyle": "LE", "medial_epicondyle": "ME"}
    assert not any("wrong segment" in w for w in validate_for_mko(trial, landmark_of=roles))
    swapped = {lab: "shank" if s == "thigh" else "thigh" for lab, s in seg.items()}
    with pytest.raises(TrialError, match="look swapped"):
        validate_for_mko(replace(trial, segment_of=swapped), landmark_of=roles)


def test_swapped_demo_marker_set_is_refused_with_reference_and_with_landmarks():
    from solver.resources import resource_path
    from solver.trials.marker_sets import MarkerSet

    demo = resource_path("demo")
    ms = MarkerSet.load(demo / "markerset.json")
    dynamic = replace(load_trial(demo / "dynamic.c3d", marker_set=ms),
                      reference=read_poses_csv(demo / "reference_poses.csv"))
    static = load_trial(demo / "static.c3d", marker_set=ms)
    roles = ms.resolve(static.labels, static.side)[1]
    assert not any("wrong segment" in w for w in validate_for_mko(dynamic))
    assert not any("wrong segment" in w for w in validate_for_mko(static, landmark_of=roles))
    for trial, kw in ((dynamic, {}), (static, {"landmark_of": roles})):
        swapped = {lab: "shank" if s == "thigh" else "thigh"
                   for lab, s in trial.segment_of.items()}
        with pytest.raises(TrialError, match="look swapped"):
            validate_for_mko(replace(trial, segment_of=swapped), **kw)


# ------------------------------------------------------------ settings and helpers
def _small_trial():
    t = np.arange(40) / 100.0
    m = np.stack([np.column_stack([t, t, t])] * 3, axis=1)
    return Trial(m, ("a", "b", "c"), t, events=[("FS", 0.05), ("FO", 0.3)])


@pytest.mark.parametrize("call, field", [
    (lambda t: crop_frames(t, "3", 10), "frame range"),
    (lambda t: crop_frames(t, 2.5, 10), "frame range"),
    (lambda t: crop_events(t, "FS", "FO", occurrence=-1), "events"),
    (lambda t: fill_gaps(t, max_gap=float("nan")), "max_gap"),
    (lambda t: lowpass(t, cutoff_hz="6"), "cut-off"),
    (lambda t: lowpass(t, cutoff_hz=1e-300), "cut-off"),  # was a LinAlgError
    (lambda t: lowpass(t, cutoff_hz=6.0, order=0), "filter order"),
    (lambda t: lowpass(t, cutoff_hz=6.0, order=400), "filter order"),
])
def test_conditioning_settings_of_the_wrong_kind_are_refused(call, field):
    with pytest.raises(TrialError) as err:
        call(_small_trial())
    assert err.value.field == field


def test_a_marker_set_path_that_is_a_fifo_does_not_block(tmp_path):
    trc = _trc(tmp_path / "ok.trc", ["A", "B"], _trc_rows())
    fifo = tmp_path / "markerset.json"
    os.mkfifo(fifo)
    with deadline(20), pytest.raises(TrialError, match="named pipe"):
        load_trial(trc, marker_set=str(fifo))


def test_trc_in_latin1_with_a_bom_less_windows_label_reads(tmp_path):
    path = _trc(tmp_path / "latin.trc", ["Genou", "Cuisse"], _trc_rows())
    path.write_bytes(path.read_bytes().replace(b"Genou", "Genoué".encode("latin-1")))
    assert read_trc(path).labels == ("Genoué", "Cuisse")


def test_a_missing_landmark_gets_its_own_message():
    # The message used to crash while being formatted (a list joined as a string).
    from solver.resources import resource_path
    from solver.trials.marker_sets import MarkerSet, segments_from_landmarks

    demo = resource_path("demo")
    ms = MarkerSet.load(demo / "markerset.json")
    static = load_trial(demo / "static.c3d", marker_set=ms)
    keep = [j for j, lab in enumerate(static.labels) if lab != "LE"]
    without = replace(static, markers=static.markers[:, keep],
                      labels=tuple(static.labels[j] for j in keep))
    with pytest.raises(TrialError, match="needs the landmarks lateral_epicondyle"):
        segments_from_landmarks(without, ms)


def test_c3d_labels_are_written_as_they_read_back(tmp_path):
    pts = np.zeros((3, 2, 3))
    with pytest.raises(TrialError, match="unique labels, none empty"):
        write_c3d(tmp_path / "x.c3d", ["x", " x "], pts, 100.0)  # the same once stripped
    with pytest.raises(TrialError, match="unique labels, none empty"):
        write_c3d(tmp_path / "x.c3d", ["x", "  "], pts, 100.0)
    write_c3d(tmp_path / "x.c3d", ["Matt:RKNE", "é Ω"], pts, 100.0)
    assert read_c3d(tmp_path / "x.c3d").file_labels == ("Matt:RKNE", "é Ω")
    assert [p.name for p in tmp_path.iterdir()] == ["x.c3d"]  # refusals wrote nothing


def test_a_file_name_with_a_nul_byte_is_refused():
    with pytest.raises(TrialError, match="not a valid file name"):
        load_trial("trial\0.c3d")


def test_trc_single_frame_with_upper_case_units(tmp_path):
    path = _trc(tmp_path / "one.trc", ["A"], [[1, 0.0, 1.0, 2.0, 3.0]])
    path.write_text(path.read_text().replace("\tmm\n", "\tMM\n"))
    trial = read_trc(path)
    assert np.allclose(trial.markers, [[[0.001, 0.002, 0.003]]])


def test_a_missing_marker_set_file_is_not_found_not_an_unknown_preset(tmp_path):
    from solver.resources import resource_path
    from solver.trials.load import load_trial

    trial = str(resource_path("demo", "dynamic.c3d"))
    missing = str(tmp_path / "missing.json")
    with pytest.raises(TrialError, match="file not found") as err:
        load_trial(trial, marker_set=missing)
    assert err.value.file == missing
    with pytest.raises(TrialError, match="no marker-set preset named 'nonsense'"):
        load_trial(trial, marker_set="nonsense")
