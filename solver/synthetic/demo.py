"""The bundled demo study: a synthetic stair ascent written as a lab would deliver it.

R2016's setting: the 10-marker set at 60 Hz, a static standing trial, and reference
bone poses at 30 Hz with fluoroscopy-like error. Files (all small, under 2 MB):

- ``static.c3d``, ``dynamic.c3d``: markers in mm (ezc3d through
  :func:`solver.trials.c3d.write_c3d`), events in the dynamic trial;
- ``reference_poses.csv``: the reference bone poses
  (:func:`solver.trials.poses_csv.write_poses_csv`, rotations row by row, mm);
- ``markerset.json``: a copy of the ``r2016_10_markers`` preset;
- ``README.md``: what the files are, that they are synthetic, and the generator
  settings (seed included) that regenerate them;
- with ``make_demo(..., truth=True)``: ``truth_poses.csv``, the true bone poses (study
  setting "truth"), and ``truth_poses.markers.json``, the skin markers without STA;
  with ``marker_format="trc"``: ``static.trc`` and ``dynamic.trc`` (full precision)
  instead of the C3D files;
- ``.kneemko-demo`` (:data:`DEMO_MARKER`): JSON {format "kneemko-demo", version, date,
  written_by, settings, files: {name: [sha256, ...]}}, what KneeMKO wrote there.

:func:`make_demo` never overwrites a file it did not write: in a folder holding a
file of a demo file's name, it goes on only if the marker says KneeMKO wrote that
file and the file is unchanged since (a demo file the user edited is theirs);
otherwise it refuses, naming the files, and writes nothing. Other files in the
folder are left alone. The files are made in a temporary folder inside the target
and renamed into place (the marker accepting old and new versions meanwhile), so an
interrupted run leaves whole files, old or new, that the next run may replace.

The generator settings are recorded in the comment lines of ``reference_poses.csv``
(and of the truth file): :func:`recorded_settings` reads them back, so a synthetic
study can be generated again with one setting changed (the artefact panel does). The
artefact's parts (``sta_split``: the thigh's share, 0.5 both in full; ``sta_modes``:
translation, rotation, deformation; ``sta_drivers``: hip, knee; see
:mod:`solver.synthetic.sta`) are recorded, and named in the study's name, only when some
part is off: the bundled demo's files are those of the full artefact.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .. import __version__
from ..files import (
    atomic_write_text,
    make_temporary_folder,
    may_write,
    nearest_existing_folder,
    remove_stale_temporaries,
)
from ..resources import resource_path
from .generator import MARKER_SETS, STA_PART_DEFAULTS, GeneratorSettings, generate_trial
from .sta import STA_DRIVERS, STA_MODES

#: Generator settings of the bundled demo (R2016: markers 60 Hz, fluoroscopy 30 Hz).
DEMO_SETTINGS = dict(task="stair_ascent", seed=2016, n_cycles=2, rate=60.0, side="right",
                     marker_set="r2016", sta_scale=1.0, noise_mm=0.5, reference_rate=30.0,
                     reference_error=(0.5, 0.6), subject_scale=1.0, knee_model="none",
                     static_s=1.0, **STA_PART_DEFAULTS)
DEMO_FILES = ("static.c3d", "dynamic.c3d", "reference_poses.csv", "static_reference_poses.csv",
              "study.json", "markerset.json",
              "README.md")
#: The true bone poses at the marker times, written with ``truth=True`` (study setting
#: "truth"; drawn beside the reference, never scored).
TRUTH_FILE = "truth_poses.csv"
#: Beside the truth: each skin marker's position in its bone frame without STA (JSON,
#: :func:`solver.study.run.truth_markers` reads it).
TRUTH_MARKERS_FILE = "truth_poses.markers.json"
#: Marker files in each ``marker_format``: C3D (a lab's format, with events; 32-bit
#: floats, ~3e-5 mm at 1 m from the origin) or OpenSim TRC text at full double
#: precision (no events), where a trial with no artefact and no noise is recovered to
#: ~1e-13 instead of the C3D's ~1e-5 deg/mm.
MARKER_FILES = {"c3d": ("static.c3d", "dynamic.c3d"), "trc": ("static.trc", "dynamic.trc")}
#: Every file name make_demo may write (what the folder check protects).
ALL_FILES = DEMO_FILES + (TRUTH_FILE, TRUTH_MARKERS_FILE) + MARKER_FILES["trc"]
#: The marker file of a folder ``kneemko demo`` wrote (not one of :data:`DEMO_FILES`:
#: it holds a date, and the bundled demo has none).
DEMO_MARKER = ".kneemko-demo"


def _readme(gt):
    s = gt.settings
    tr = gt.trial
    ref = tr.reference
    peaks = gt.sta_peak_mm()
    peak_text = ", ".join(f"{k} {v:.0f}" for k, v in peaks.items())
    parts = sta_parts_text(s.to_dict())
    parts = f" Only part of it is kept: {parts} (`solver.synthetic.sta`)." if parts else ""
    U = gt.U_true
    ranges = "; ".join(f"{n} {lo:.1f} to {hi:.1f} {u}" for n, u, lo, hi in zip(
        ("EF", "AA", "IER", "LM", "AP", "PD"), ("deg",) * 3 + ("mm",) * 3,
        U.min(0), U.max(0)))
    settings = "\n".join(f"| {k} | {v} |" for k, v in s.to_dict().items())
    return f"""# KneeMKO demo study: synthetic stair ascent

**These data are synthetic.** They were made by KneeMKO's generator
(`solver.synthetic.generate_trial`) to resemble the setting of Richard et al. 2016
(PLoS ONE 11:e0157010): the R2016 10-marker set at {s.rate:g} Hz, a static trial,
and reference bone poses at {ref.rate:.0f} Hz with fluoroscopy-like error. No person
was measured. Regenerate them with `kneemko demo --out DIR` (or
`solver.synthetic.demo.make_demo(DIR)`): the same settings and seed give the same
files.

## Files

- `static.c3d`: standing at full extension, {tr.static.n_frames} frames at {s.rate:g} Hz,
  markers {', '.join(tr.static.labels)} (mm), with noise but no soft tissue
  artefact.
- `dynamic.c3d`: {s.n_cycles} stair-ascent cycles, {tr.n_frames} frames at {s.rate:g} Hz
  ({tr.time[-1]:.2f} s), the same markers (mm), foot strike and foot off events.
- `reference_poses.csv`: femur (`thigh`) and tibia (`shank`) bone poses at
  {ref.n_frames} time stamps ({ref.rate:.0f} Hz): rotation (bone frame to laboratory)
  row by row, origin in mm.
- `markerset.json`: the marker set (a copy of the `r2016_10_markers` preset): TH1-TH4,
  LE, ME on the thigh, FH, TT, LM, MM on the shank. There are no pelvis markers, so
  the thigh's proximal point is a virtual point 0.4 m from the knee centre towards
  the centroid of the thigh markers.

Laboratory frame: X forward, Y to the left, Z up (metres in the solver, mm in the
files). Time starts at 0 s in every file (C3D first frame 1).

## How the data were made

- Motion: a stair-ascent template (knee flexion {gt.flexion.min():.0f} to
  {gt.flexion.max():.0f} deg, hip flexion {gt.hip_angles[:, 0].min():.0f} to
  {gt.hip_angles[:, 0].max():.0f} deg, hip adduction and rotation of a few degrees),
  climbing two steps of 0.17 m per cycle.
- Knee: secondary DoFs coupled to flexion (Walker et al. 1988 curves times seeded
  gains 0.7-1.0) plus a smooth random variation. True ranges (project convention:
  extension, adduction, internal rotation, lateral, anterior, proximal positive):
  {ranges}.
- Soft tissue artefact (Bonci et al. 2014 style): each marker moves in its bone
  frame as a linear combination of the hip's three angles and the knee flexion,
  mostly as a rigid motion of each segment's markers.{parts} Peak displacement per marker
  (mm): {peak_text}. Then white noise of {s.noise_mm:g} mm on every coordinate.
- Reference: the true bone frames plus a random error per frame of
  {s.reference_error[0]:g} mm per origin coordinate and {s.reference_error[1]:g} deg per
  rotation-vector component (fluoroscopy-like), sampled at {ref.rate:.0f} Hz.

## Bone frames of the reference

ISB axes for both bones: X anterior, Y proximal, Z to the right.

- femur (`thigh` rows): origin at the knee centre (mid-epicondyles), Z along the
  epicondyle markers, X = unit(v x Z) with v from the knee centre to the marker
  set's virtual hip point, Y = Z x X. It is the femur frame of the knee joint
  coordinate system MKO builds from the static trial.
- tibia (`shank` rows): origin at the knee centre of the static pose (fixed in the
  tibia); it coincides with the femur frame in the static pose. It is therefore
  the aligned tibia frame of R2016 Eq 5.

Reference knee kinematics follow from the two frames directly (Grood & Suntay JCS,
no further alignment): `solver.synthetic.generator.U_from_bone_frames`.

## Generator settings

| setting | value |
|---|---|
{settings}

Provenance of the trials loaded from these files: format C3D; the generator's
own `Trial` objects carry format "synthetic" and these settings.
"""


def _sha256(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def _written_before(out):
    """{file name: [sha256 of each version KneeMKO wrote]} from the folder's marker."""
    from ..files import read_json

    try:
        d = read_json(out / DEMO_MARKER, "demo marker")  # bounded, regular files only
        files = d["files"] if d.get("format") == "kneemko-demo" else {}
        return {k: list(v) for k, v in files.items() if isinstance(v, list)}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}


def check_demo_folder(out_dir):
    """Refuse a folder where writing the demo would overwrite files KneeMKO did not write.

    Parameters
    ----------
    out_dir : str or path

    Raises
    ------
    TrialError
        Naming the folder and the files (absent, or written by ``kneemko demo`` and
        unchanged since, are the only files it replaces), or when it is not a folder
        or not writable.
    """
    from ..trials.trial import TrialError

    out = Path(os.path.abspath(os.fspath(out_dir)))
    if os.path.lexists(out) and not out.is_dir():
        raise TrialError(out, "--out", "is a file, not a folder; choose another folder")
    where = nearest_existing_folder(out)
    if not os.path.isdir(where):
        raise TrialError(out, "--out", f"{where} is a file, not a folder; choose another "
                         "folder")
    if not may_write(where):
        raise TrialError(out, "--out", f"{where} is not writable; choose another folder")
    if not out.is_dir():
        return
    before = _written_before(out)
    theirs = [n for n in ALL_FILES if os.path.lexists(out / n)
              and (not (out / n).is_file() or _sha256(out / n) not in before.get(n, ()))]
    if theirs:
        raise TrialError(out, "--out", f"{', '.join(theirs)} already "
                         f"exist{'s' * (len(theirs) == 1)} and kneemko demo did not write "
                         "them (or they were changed since); "
                         "they are never overwritten: choose another (new or empty) folder or "
                         "move them")


def _normalised(settings):
    """:data:`DEMO_SETTINGS` with ``settings`` over them, lists as tuples and the STA
    modes and drivers in their canonical order (as the generator records them)."""
    s = {**DEMO_SETTINGS, **settings}
    for key, names in (("sta_modes", STA_MODES), ("sta_drivers", STA_DRIVERS)):
        s[key] = tuple(n for n in names if n in set(s[key]))
    s["reference_error"] = tuple(s["reference_error"])
    return s


def sta_parts_text(settings):
    """The artefact's parts that are off, in words ("" for the full artefact).

    Parameters
    ----------
    settings : dict
        Generator settings (:data:`DEMO_SETTINGS` with overrides).

    Returns
    -------
    str
        e.g. "thigh share 0.25; translation + rotation; knee-driven"
    """
    s = _normalised(settings)
    parts = []
    if float(s["sta_split"]) != STA_PART_DEFAULTS["sta_split"]:
        parts.append(f"thigh share {float(s['sta_split']):.2f}")
    if s["sta_modes"] != STA_MODES:
        parts.append(" + ".join(s["sta_modes"]) or "no mode")
    if s["sta_drivers"] != STA_DRIVERS:
        parts.append(f"{s['sta_drivers'][0]}-driven" if s["sta_drivers"] else "no driver")
    return "; ".join(parts)


def study_name(settings):
    """The study's name: the bundled demo's, or one describing the generator settings.

    Parameters
    ----------
    settings : dict
        Generator settings (:data:`DEMO_SETTINGS` with overrides).

    Returns
    -------
    str
        e.g. "Synthetic stair ascent, hinge truth, STA 1.0, noise 0.5 mm, ref. error 0",
        with the artefact's parts that are off in brackets after the STA amplitude
        ("STA 1.0 (thigh share 0.00; knee-driven)").
    """
    s = _normalised(settings)
    if {k: s[k] for k in DEMO_SETTINGS} == _normalised({}):
        return f"Synthetic {s['task'].replace('_', ' ')} demo (seed {s['seed']})"
    e_mm, e_deg = s["reference_error"]
    ref = "0" if e_mm == 0 and e_deg == 0 else f"{e_mm:g} mm / {e_deg:g} deg"
    parts = sta_parts_text(s)
    return (f"Synthetic {s['task'].replace('_', ' ')}, {s['knee_model']} truth, STA "
            f"{float(s['sta_scale']):.1f}{f' ({parts})' if parts else ''}, noise "
            f"{float(s['noise_mm']):g} mm, ref. error {ref}, seed {s['seed']}")


#: The comment line that records the generator settings (reference and truth files).
SETTINGS_COMMENT = "Generator settings: "
_COMMENT_BYTES = 64 * 1024  # the comment lines come first and are short


def recorded_settings(study):
    """The generator settings of a synthetic study KneeMKO wrote (with a truth), or None.

    Parameters
    ----------
    study : solver.study.study_file.Study

    Returns
    -------
    dict or None
        ``make_demo`` keyword arguments (every generator setting: those the study was
        generated with, read from the comment lines of its truth file or, failing that,
        its reference file), or None for a study without a truth or whose files hold no
        such record (a lab's trial, the bundled demo).
    """
    if not study.settings.get("truth"):
        return None
    fields = set(GeneratorSettings.__dataclass_fields__)
    for key in ("truth", "reference"):
        path = study.resolve(key)
        if not path or path == "trial" or not os.path.isfile(path):
            continue
        try:
            with open(path, encoding="utf-8") as fh:
                head = fh.read(_COMMENT_BYTES)
        except (OSError, UnicodeDecodeError):
            continue
        for line in head.splitlines():
            if not line.startswith("#"):
                break
            text = line[1:].strip()
            if not text.startswith(SETTINGS_COMMENT):
                continue
            try:
                d = json.loads(text[len(SETTINGS_COMMENT):])
            except ValueError:
                break
            if not isinstance(d, dict) or not fields - set(STA_PART_DEFAULTS) <= set(d):
                break
            out = {**STA_PART_DEFAULTS, **{k: v for k, v in d.items() if k in fields}}
            for k in ("reference_error", "sta_modes", "sta_drivers"):
                if isinstance(out[k], list):
                    out[k] = tuple(out[k])
            return out
    return None


def marker_format(settings):
    """The marker format for these generator settings (what the synthetic-trial dialog
    writes).

    Parameters
    ----------
    settings : dict
        make_demo overrides (``sta_scale``, the STA modes and drivers, ``noise_mm``).

    Returns
    -------
    str
        "trc" (full precision) for a trial with no artefact (STA 0, or no mode or no
        driver of it) and no noise, where C3D's
        32-bit floats would be the only error left; "c3d" (with events) otherwise.
    """
    s = _normalised(settings)
    no_sta = float(s["sta_scale"]) == 0 or not s["sta_modes"] or not s["sta_drivers"]
    return "trc" if no_sta and float(s["noise_mm"]) == 0 else "c3d"


def _file_names(truth, marker_format):
    """The files one make_demo call writes."""
    names = [n for n in DEMO_FILES if n not in MARKER_FILES["c3d"]]
    truth_files = [TRUTH_FILE, TRUTH_MARKERS_FILE] if truth else []
    return tuple(list(MARKER_FILES[marker_format]) + names + truth_files)


def make_demo(out_dir, truth=False, marker_format="c3d", **overrides):
    """Write the demo study into ``out_dir`` (created if needed), never over a user's files.

    Parameters
    ----------
    out_dir : str or path
        A new or empty folder, or one holding a demo KneeMKO wrote (module docstring);
        other files in it are left alone.
    truth : bool
        Also write :data:`TRUTH_FILE`, the true bone poses at the marker times, named by
        the study's "truth" setting (the synthetic-trial dialog does; the bundled demo
        does not).
    marker_format : {"c3d", "trc"}
        How the static and dynamic markers are written (:data:`MARKER_FILES`): C3D
        (default, with events) or full-precision TRC text (no events), for a trial whose
        exact recovery should not be limited by the C3D's 32-bit floats.
    **overrides
        Generator settings replacing :data:`DEMO_SETTINGS` (tests use a shorter trial),
        e.g. ``reference_error=(0, 0)`` for a perfect reference, or the artefact's
        parts ``sta_split``, ``sta_modes``, ``sta_drivers`` (:func:`generate_trial`).
        The study's name describes them (:func:`study_name`).

    Returns
    -------
    dict file name -> Path
        The files written (absolute paths).

    Raises
    ------
    TrialError
        When a file would be overwritten that KneeMKO did not write (nothing written).
    OSError
        When the folder cannot be written (nothing replaced).
    """
    out = Path(os.path.abspath(os.fspath(out_dir)))
    if marker_format not in MARKER_FILES:
        raise ValueError(f"marker_format: expected one of {', '.join(MARKER_FILES)}, got "
                         f"{marker_format!r}")
    check_demo_folder(out)
    settings = {**DEMO_SETTINGS, **overrides}
    gt = generate_trial(**settings)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out)
    tmp = Path(make_temporary_folder(out, "kneemko-demo"))
    try:
        _write_demo(tmp, gt, settings, truth, marker_format)
        names = _file_names(truth, marker_format)
        new = {n: _sha256(tmp / n) for n in names}
        check_demo_folder(out)  # again: files may have appeared while generating
        before = _written_before(out)

        def marker(files):
            return json.dumps({
                "format": "kneemko-demo", "version": 1,
                "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "written_by": f"KneeMKO {__version__} (solver.synthetic.demo.make_demo)",
                "settings": {k: list(v) if isinstance(v, tuple) else v
                             for k, v in settings.items()},
                "files": files}, indent=1) + "\n"

        # Old and new versions are both KneeMKO's while the files are being swapped
        # (an interrupted swap is then no reason to refuse the next run).
        atomic_write_text(out / DEMO_MARKER, marker(
            {n: sorted(set(before.get(n, [])) | {h}) for n, h in new.items()}))
        for n in names:
            os.replace(tmp / n, out / n)
        # A truth file of an earlier run stays KneeMKO's (the next run may replace it).
        kept = {n: before[n] for n in ALL_FILES if n not in new and n in before}
        atomic_write_text(out / DEMO_MARKER, marker({**kept, **{n: [h] for n, h in
                                                                 new.items()}}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {name: out / name for name in names}


def _write_trc(path, labels, markers_m, rate):
    """An OpenSim TRC file (mm) holding every digit of the markers (``repr``).

    The rate is written as its nominal value (10 significant digits): a generator's rate
    such as 60.00000000000021 Hz would put the last frame's time a hair before the
    reference's, which then drops that frame from the comparison.
    """
    n, m = markers_m.shape[:2]
    rate = float(f"{float(rate):.10g}")
    rows = ["PathFileType\t4\t(X/Y/Z)\t" + Path(path).name,
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
            "OrigDataStartFrame\tOrigNumFrames",
            f"{rate!r}\t{rate!r}\t{n}\t{m}\tmm\t{rate!r}\t1\t{n}",
            "Frame#\tTime\t" + "\t\t\t".join(labels),
            "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(m))]
    mm = markers_m.reshape(n, -1) * 1000.0
    rows += [f"{f + 1}\t{f / rate!r}\t" + "\t".join(map(repr, mm[f].tolist()))
             for f in range(n)]
    Path(path).write_text("\n".join(rows) + "\n", encoding="utf-8")


def _write_demo(out, gt, settings, truth=False, marker_format="c3d"):
    """Write the files of one make_demo call (:func:`_file_names`) into the folder ``out``."""
    from ..trials.c3d import write_c3d
    from ..trials.poses_csv import write_poses_csv

    tr = gt.trial
    desc = f"KneeMKO synthetic demo ({settings['task']}, seed {settings['seed']})"
    paths = {name: out / name for name in DEMO_FILES}
    static_file, dynamic_file = MARKER_FILES[marker_format]
    if marker_format == "trc":
        _write_trc(out / static_file, tr.static.labels, tr.static.markers, tr.rate)
        _write_trc(out / dynamic_file, tr.labels, tr.markers, tr.rate)
    else:
        write_c3d(paths["static.c3d"], tr.static.labels, tr.static.markers, tr.rate,
                  description=desc + ", static")
        write_c3d(paths["dynamic.c3d"], tr.labels, tr.markers, tr.rate, events=tr.events,
                  description=desc)
    comment = ("KneeMKO synthetic demo: reference bone poses (femur = thigh, tibia = shank), "
               "true frames plus fluoroscopy-like error.\n"
               "ISB axes (X anterior, Y proximal, Z right); both origins at the knee centre; "
               "the tibia frame coincides with the femur frame in the static pose.\n"
               f"{SETTINGS_COMMENT}{gt.settings.to_json()}")
    write_poses_csv(paths["reference_poses.csv"], tr.reference, unit="mm", comment=comment)
    # The bone poses during the static trial place the model's segments in the bone
    # frames, so the reference kinematics use the model's own points and frames.
    from .generator import _poses

    n_static = tr.static.n_frames
    static_poses = _poses(gt.kinematics, np.repeat(np.atleast_2d(gt.x_static), n_static, 0),
                          tr.static.time, "synthetic truth (static)")
    write_poses_csv(paths["static_reference_poses.csv"], static_poses, unit="mm",
                    comment="KneeMKO synthetic demo: bone poses during the static trial "
                            "(exact), same frames as reference_poses.csv")
    study = {"format": "kneemko-study", "version": 1, "name": study_name(settings),
             "trial": dynamic_file, "static": static_file,
             "reference": "reference_poses.csv",
             "static_reference": "static_reference_poses.csv",
             "marker_set": "markerset.json"}
    if truth:
        write_poses_csv(out / TRUTH_FILE, gt.true_poses, unit="mm",
                        comment="KneeMKO synthetic trial: the TRUE bone poses at the marker "
                                "times (no reference error), same frames as "
                                "reference_poses.csv\n"
                                f"{SETTINGS_COMMENT}{gt.settings.to_json()}")
        study["truth"] = TRUTH_FILE
        seg_name = ("thigh", "shank")
        doc = {"format": "kneemko-truth-markers", "version": 1, "unit": "mm",
               "frames": f"bone frames of {TRUTH_FILE} (thigh = femur, shank = tibia)",
               "markers": {lab: {"segment": seg_name[gt.subject.local[lab][0]],
                                 "local": (gt.subject.local[lab][1] * 1000.0).tolist()}
                           for lab in tr.labels}}
        (out / TRUTH_MARKERS_FILE).write_text(json.dumps(doc, indent=1) + "\n",
                                              encoding="utf-8")
    paths["study.json"].write_text(json.dumps(study, indent=2) + "\n", encoding="utf-8")
    preset = resource_path("presets", "marker_sets", f"{MARKER_SETS[settings['marker_set']]}.json")
    shutil.copyfile(preset, paths["markerset.json"])
    readme = _readme(gt)
    if marker_format == "trc":
        readme += ("\nThe markers of this study are in `static.trc` and `dynamic.trc` "
                   "(OpenSim TRC, mm, every digit; no events) instead of the C3D files "
                   "described above.\n")
    if truth:
        readme += (f"\n`{TRUTH_FILE}`: the true bone poses at the marker times (no "
                   "reference error), study setting `truth`: drawn, never scored; "
                   f"`{TRUTH_MARKERS_FILE}`: each skin marker's position in its bone frame "
                   "without soft tissue artefact (mm).\n")
    paths["README.md"].write_text(readme, encoding="utf-8")


def demo_main(out_dir) -> int:
    """``kneemko demo --out DIR``: write the demo study and print where and what.

    Returns
    -------
    int
        0 on success, 1 (with one message on stderr naming the folder) when the
        files cannot be written or would overwrite files KneeMKO did not write.
    """
    from ..trials.trial import TrialError

    out = os.path.abspath(os.fspath(out_dir))
    try:
        paths = make_demo(out)
    except TrialError as err:
        print(f"kneemko demo: cannot write the demo study to {out}: {err.problem}",
              file=sys.stderr)
        return 1
    except OSError as err:
        print(f"kneemko demo: cannot write the demo study to {out}: {err.strerror or err}",
              file=sys.stderr)
        return 1
    total = 0
    print(f"Synthetic demo study (stair ascent, seed {DEMO_SETTINGS['seed']}) written to "
          f"{out}:")
    for name, p in paths.items():
        size = p.stat().st_size
        total += size
        print(f"  {name:<22} {size / 1024:8.1f} kB")
    print(f"  {'total':<22} {total / 1024:8.1f} kB")
    return 0


def demo_total_bytes(out_dir):
    """Total size (bytes) of the demo files in ``out_dir``."""
    return int(np.sum([(Path(out_dir) / n).stat().st_size for n in DEMO_FILES]))
