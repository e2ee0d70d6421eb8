"""Open any supported trial file, and describe what was loaded (``kneemko inspect``).

Formats by extension: ``.c3d`` (ezc3d, read in a child process), ``.mat`` / ``.xml``
(ISB soft tissue artefact format), ``.trc`` (OpenSim), ``.csv`` (reference poses
only). Segments are assigned from a marker set: the one given, or the first preset
whose markers are all in the file (right side tried before left).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .marker_sets import COMPUTED_CENTRE, MarkerSet, assign_segments, find_preset
from .trial import SEGMENTS, Trial, TrialError, check_input_file, check_rate

EXTENSIONS = {".c3d": "C3D", ".mat": "ISB STA (MATLAB)", ".xml": "ISB STA (XML)",
              ".trc": "OpenSim TRC", ".csv": "reference poses CSV"}
#: Label fragments of thigh, knee, shank and ankle markers in the marker sets in use
#: (Plug-in Gait, CGM, clusters, ISB, OpenSim, Qualisys, Helen Hayes): a file with none
#: of them is most likely not a lower-limb trial (e.g. an upper-limb recording).
_LOWER_LIMB = re.compile(r"thi|kne|tib|ank|thigh|shank|shin|femur|tibia|fib|mall|troch|"
                         r"patel|fle|fme|fal|tam|(^|[^a-z])[lr]?(th|sk|sh|fe|ti)[_ ]?\d|"
                         r"^[lr][_ ]?([ts]\d|k[lm]$)",
                         re.IGNORECASE)
#: Size class of each extension (solver.trials.trial.MAX_FILE_BYTES).
_KINDS = {".c3d": "C3D", ".mat": "MATLAB", ".xml": "XML", ".trc": "text", ".csv": "text"}


def load_trial(path, marker_set=None, side=None, rate=None):
    """Load a trial file; assign segments from ``marker_set`` or a matching preset.

    Parameters
    ----------
    path : str or Path
    marker_set : MarkerSet, str (preset name or file path) or None
    side : "right", "left" or None (from the file or the matching preset)
    rate : float or None
        Sampling rate (Hz) that overrides the free-text one of an ISB STA file (a
        study's or the command line's). Other formats state their rate in a numeric
        field: a different rate is refused there rather than silently re-timing them.

    Returns
    -------
    Trial (reference-pose CSV files give a Trial with no markers and a reference)

    Raises
    ------
    TrialError
    """
    path = os.fspath(path)
    ext = Path(path).suffix.lower()
    # Folders, FIFOs, devices and oversized files are refused before any reader runs.
    check_input_file(path, _KINDS.get(ext, "text"), f"a trial file ({', '.join(EXTENSIONS)})")
    if ext not in EXTENSIONS:
        raise TrialError(path, "", f"unsupported file type {ext or '(none)'}; expected one of "
                         f"{', '.join(EXTENSIONS)}")
    if rate is not None:
        rate = check_rate(path, "rate", rate)
    if ext == ".c3d":
        from .c3d import c3d_to_trial, read_c3d

        trial = c3d_to_trial(read_c3d(path), path, side=side or "right")
    elif ext in (".mat", ".xml"):
        from .isb_sta import load_isb_sta

        trial = load_isb_sta(path, rate=rate)
    elif ext == ".trc":
        from .trc import read_trc

        trial = read_trc(path)
    else:
        from .poses_csv import read_poses_csv

        poses = read_poses_csv(path)
        trial = Trial(np.zeros((len(poses.time), 0, 3)), (), poses.time, reference=poses)
        trial.provenance.file, trial.provenance.format = path, "reference poses CSV"
    if rate is not None and ext not in (".mat", ".xml") and trial.n_frames > 1 \
            and abs(trial.rate - rate) > 1e-6 * rate:
        raise TrialError(path, "rate", f"a rate of {rate:g} Hz was given, but this "
                         f"{EXTENSIONS[ext]} file's own time stamps are at {trial.rate:.6g} Hz; "
                         "a rate override is only for ISB STA files, whose rate is free text")
    if ext == ".csv":
        return trial
    if side is not None and side != trial.side:
        from dataclasses import replace

        trial = replace(trial, side=side)
    if trial.segment_of:
        return trial
    if isinstance(marker_set, (str, os.PathLike)):
        name = os.fspath(marker_set)
        # A preset is a bare name; anything that looks like a path is a file (a missing
        # one is "file not found", not "no preset named /abs/path.json").
        if os.path.exists(name) or name.lower().endswith(".json") or os.sep in name \
                or (os.altsep and os.altsep in name):
            # A FIFO or a device given as the marker set would block or never end.
            check_input_file(name, "text", "a marker-set .json file")
            marker_set = MarkerSet.load(name)
        else:
            marker_set = MarkerSet.preset(name)
    if marker_set is None:
        for s in ([side] if side else ["right", "left"]):
            marker_set = find_preset(trial.labels, s)
            if marker_set is not None:
                if s != trial.side:
                    from dataclasses import replace

                    trial = replace(trial, side=s)
                break
    if marker_set is None:
        hint = ""
        if trial.labels and not any(_LOWER_LIMB.search(lab) for lab in trial.labels):
            hint = (f"; none of the {len(trial.labels)} markers is named like a thigh or "
                    "shank marker (e.g. THI, KNE, TIB, ANK, thigh, shank, femur, tibia, "
                    "knee): is this a lower-limb trial?")
        trial.provenance.warn("no marker-set preset matches these labels: segments are not "
                              "assigned (choose or make a marker set)" + hint)
        return trial
    trial = assign_segments(trial, marker_set)
    trial.provenance.warn(f"segments assigned with marker set '{marker_set.name}'")
    return trial


#: Plug-in Gait subject measurements listed first by :func:`format_description`.
_KEY_PARAMETERS = ("Bodymass", "Height", "LLegLength", "RLegLength", "LKneeWidth",
                   "RKneeWidth", "LAnkleWidth", "RAnkleWidth", "InterAsisDistance",
                   "MarkerDiameter", "LegLength", "KneeWidth", "AnkleWidth")
_SHOWN = 12


def describe(trial: Trial):
    """What was loaded, as a JSON-friendly dict (``kneemko inspect``).

    Markers and their gaps are the skin markers only; the model outputs a C3D file
    holds (joint angles, forces, moments, powers, scalars, virtual points) are listed
    apart in ``model_outputs`` {kind: [labels]} with ``output_units``, and the subject
    parameters in ``subject`` {name: value in the file's units}.
    """
    p = trial.provenance
    ref = trial.reference
    per_seg = {s: trial.segment_markers(s) for s in SEGMENTS}
    visible = np.all(np.isfinite(trial.markers), axis=2) if trial.markers.size else None
    out = {
        "file": p.file,
        "format": p.format,
        "frames": trial.n_frames,
        "rate_hz": None if not np.isfinite(trial.rate) else round(trial.rate, 6),
        "duration_s": float(trial.time[-1] - trial.time[0]) if trial.n_frames else 0.0,
        "units": p.units,
        "side": trial.side,
        "lab": p.lab, "task": p.task,
        "markers": list(trial.labels),
        "markers_per_segment": per_seg,
        "unassigned_markers": [lab for lab in trial.labels if lab not in trial.segment_of],
        "frames_with_enough_markers": {
            s: int(np.sum(visible[:, [trial.labels.index(lab) for lab in per_seg[s]]].sum(1)
                          >= 3)) if visible is not None and per_seg[s] else 0
            for s in SEGMENTS},
        "landmarks": sorted(trial.landmarks),
        "static_trial": None if trial.static is None else trial.static.provenance.file,
        "reference": None if ref is None else {
            "segments": sorted(ref.rotation), "frames": ref.n_frames,
            "rate_hz": None if not np.isfinite(ref.rate) else round(ref.rate, 6),
            "source": ref.source,
            "frames_with_both_poses": int(np.sum(np.all(
                [np.all(np.isfinite(ref.rotation[s]), axis=(1, 2)) for s in ref.rotation],
                axis=0))),
        },
        "events": [{"label": lab, "time_s": float(t)} for lab, t in trial.events],
        "gaps": trial.gap_report(),
        "model_outputs": {k: list(v) for k, v in trial.outputs.items() if v},
        "output_units": {k: trial.outputs_units.get(k, "") for k, v in trial.outputs.items()
                         if v},
        "subject": {k: float(v) for k, v in trial.subject.items()},
        "lab_knee_angles": _lab_angles(trial),
        "conditioning": list(p.conditioning),
        "warnings": list(p.warnings),
        "acknowledgement": p.acknowledgement,
    }
    return out


def _lab_angles(trial):
    """{side: output label} of the lab's own knee angles the trial holds."""
    from .lab_angles import lab_knee_angles

    out = {}
    for side in ("right", "left"):
        lab = lab_knee_angles(trial, side) if trial.outputs else None
        if lab is not None:
            out[side] = lab.source
    return out


def format_description(d):
    """Human-readable text of :func:`describe`'s dict."""
    lines = [f"{d['file']}  ({d['format']})",
             f"  frames {d['frames']}, rate {d['rate_hz']} Hz, duration {d['duration_s']:.3f} s, "
             f"{d['side']} knee" + (f", task {d['task']}" if d["task"] else "")
             + (f", lab {d['lab']}" if d["lab"] else ""),
             f"  units: {d['units'] or 'n/a'}"]
    for s in SEGMENTS:
        m = d["markers_per_segment"][s]
        lines.append(f"  {s}: {len(m)} markers ({', '.join(m) or 'none'}), "
                     f"{d['frames_with_enough_markers'][s]} frames with >= 3 visible")
    if d["unassigned_markers"]:
        lines.append(f"  other markers: {len(d['unassigned_markers'])}")
    if d["landmarks"]:
        lines.append(f"  landmarks: {', '.join(d['landmarks'])}")
    r = d["reference"]
    lines.append("  reference poses: " + ("none" if r is None else
                 f"{', '.join(r['segments'])}, {r['frames']} frames at {r['rate_hz']} Hz "
                 f"({r['source']}), {r['frames_with_both_poses']} with both poses"))
    if d["events"]:
        lines.append("  events: " + ", ".join(f"{e['label']} {e['time_s']:.3f} s"
                                              for e in d["events"]))
    outputs = d.get("model_outputs") or {}
    if outputs:
        lines.append("  model outputs (not markers): " + "; ".join(
            f"{len(labs)} {kind}" + (f" [{d['output_units'][kind]}]"
                                     if d.get("output_units", {}).get(kind) else "")
            + f" ({', '.join(labs[:4])}{', …' if len(labs) > 4 else ''})"
            for kind, labs in outputs.items()))
    lab = d.get("lab_knee_angles") or {}
    if lab:
        lines.append("  lab knee angles: " + ", ".join(f"{v} ({k})" for k, v in lab.items())
                     + " (the lab model's, a comparison when there is no bone reference)")
    subject = d.get("subject") or {}
    if subject:
        names = [k for k in _KEY_PARAMETERS if k in subject]
        names += [k for k in subject if k not in names]
        more = len(names) - _SHOWN
        lines.append("  subject parameters (file units): " + ", ".join(
            f"{k} {subject[k]:g}" for k in names[:_SHOWN])
            + (f" and {more} more (--json lists them)" if more > 0 else ""))
    gaps = {k: v for k, v in d["gaps"].items() if v["missing"]}
    lines.append(f"  gaps: {'none' if not gaps else ''}")
    for k, v in gaps.items():
        lines.append(f"    {k}: {v['missing']} missing samples in {v['gaps']} gaps, "
                     f"longest {v['longest_gap']}")
    for c in d["conditioning"]:
        lines.append(f"  conditioning: {c}")
    for w in d["warnings"]:
        # How a joint centre was computed ("RHJC (Davis 1991): hip joint centre by ...")
        # is provenance, not a warning.
        lines.append(f"  {'note' if COMPUTED_CENTRE.match(w) else 'warning'}: {w}")
    if d["acknowledgement"]:
        lines.append(f"  please acknowledge: {d['acknowledgement']}")
    return "\n".join(lines)
