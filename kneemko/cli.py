"""The ``kneemko`` command: the GUI with no arguments, headless verbs as subcommands."""

from __future__ import annotations

import argparse
import sys

from solver import __version__


def _parser():
    p = argparse.ArgumentParser(
        prog="kneemko",
        description="Knee multi-body kinematics optimisation: explore soft tissue artefact "
                    "compensation with six knee joint models.")
    p.add_argument("--version", action="version", version=f"kneemko {__version__}")
    sub = p.add_subparsers(dest="command")
    b = sub.add_parser("bench", help="measure solver speed against a per-frame SLSQP baseline")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--models", default="all",
                   help="comma-separated model codes (default: all)")
    b.add_argument("--frames", type=int, default=1000, help="frames of the synthetic trial")
    b.add_argument("--baseline-frames", type=int, default=50,
                   help="frames solved one by one by the SLSQP baseline")
    b.add_argument("--repeats", type=int, default=5, help="batched solves (median is kept)")
    b.add_argument("--no-study", action="store_true",
                   help="skip the study and sensitivity lines (real trial)")
    b.add_argument("--no-gui", action="store_true", help="skip the GUI timings")
    b.add_argument("--gui-load", type=int, default=0, metavar="N",
                   help="N busy processes beside the GUI timings (a loaded machine)")
    b.add_argument("--no-real", action="store_true",
                   help="skip the models on the shared ISB trials (../shared/data/isb_sta)")
    i = sub.add_parser("inspect", help="print what a trial file contains")
    i.add_argument("file", help="C3D, ISB STA (.mat/.xml), TRC, or reference-pose CSV")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.add_argument("--marker-set", default=None, help="marker-set preset name or file")
    i.add_argument("--side", choices=("right", "left"), default=None)
    i.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sampling rate of an ISB file, instead of its free-text one")
    i.add_argument("--static", default=None, help="static (calibration) trial file")
    i.add_argument("--reference", default=None, help="reference-pose CSV file")
    i.add_argument("--crop", nargs=2, type=int, metavar=("FIRST", "LAST"),
                   help="keep frames FIRST..LAST (0-based)")
    i.add_argument("--between-events", nargs=2, metavar=("START", "END"),
                   help="keep the frames between two events")
    i.add_argument("--fill-gaps", type=int, metavar="N", help="fill gaps up to N samples")
    i.add_argument("--lowpass", type=float, metavar="HZ",
                   help="zero-lag Butterworth low-pass cut-off")
    for name, helptext in (("run", "run a study (or a trial carrying its own reference)"),
                           ("sensitivity", "run the stiffness sensitivity analysis of a study"),
                           ("sweep-w", "run the w sweep of the elastic model of a study")):
        r = sub.add_parser(name, help=helptext)
        if name == "run":
            r.add_argument("study", nargs="+", metavar="INPUT",
                           help="a study file (.json, one trial or many: \"trials\"), a "
                                "trial file, several trial files, or a folder of them")
            r.add_argument("--workers", type=int, default=None, metavar="N",
                           help="several trials: N local dask worker processes (default: "
                                "the machine's cores; 1: in this process)")
            r.add_argument("--sensitivity", type=int, default=None, metavar="N",
                           help="also run N stiffness-sensitivity runs (per trial), as "
                                "kneemko sensitivity --runs N does")
            r.add_argument("--scheduler", default=None, metavar="ADDRESS",
                           help="several trials: run on this dask scheduler "
                                "(tcp://HOST:PORT) instead of local workers")
        else:
            r.add_argument("study", help="study file (.json) or a trial file (ISB .mat/.xml)")
        r.add_argument("--models", default=None,
                       help="all, or comma-separated codes (none,spherical,hinge,parallel,"
                            "parallel_soft,coupling,elastic)")
        r.add_argument("--rate", type=float, default=None, metavar="HZ",
                       help="sampling rate of an ISB trial, instead of its free-text one")
        r.add_argument("--out", default=None,
                       help="results folder: new, empty, or one KneeMKO wrote (default: "
                            "beside the study, kneemko_results/<name>)")
        r.add_argument("--json", action="store_true",
                       help="print the statistics as one JSON object on stdout")
        r.add_argument("--runs", type=int, default=None, help="sensitivity runs (default 511)")
        r.add_argument("--seed", type=int, default=None, help="sensitivity seed")
        r.add_argument("--candidates", type=int, default=None,
                       help="Latin hypercube candidates (default 1e5; R2016 drew 1.6e6)")
        r.add_argument("--w-range", nargs=3, type=float, metavar=("LO", "HI", "N"),
                       help="w sweep: log range and number of values")
        _trial_options(r)
    rp = sub.add_parser("report", help="write a PDF or HTML report of a study")
    rp.add_argument("study", help="study file (.json), a trial file (ISB .mat/.xml), a "
                    "folder of trials, or a results folder of kneemko run (one or several "
                    "trials)")
    _trial_options(rp)
    rp.add_argument("-o", "--output", required=True, help="FILE.pdf or FILE.html")
    rp.add_argument("--results", default=None,
                    help="results folder of kneemko run (default: beside the study, "
                         "kneemko_results/<name>; run when missing)")
    d = sub.add_parser("demo", help="regenerate the bundled demo study")
    d.add_argument("--out", required=True,
                   help="output folder (its files are never overwritten unless kneemko demo "
                        "wrote them)")
    return p


def _trial_options(r):
    """Options shared by run, sensitivity, sweep-w and report (they override the study)."""
    r.add_argument("--static", default=None, metavar="FILE",
                   help="static (calibration) trial: the model is built from its landmarks")
    r.add_argument("--marker-set", default=None, metavar="FILE|PRESET",
                   help="marker-set file or preset name (default: detected from the labels)")
    r.add_argument("--side", default=None, help="right or left (default: from the file; a "
                   "file with both legs models the right knee)")
    r.add_argument("--w", default=None, metavar="auto|VALUE",
                   help="elastic weight: a number, or auto (R2016's rule: marker and energy "
                        "terms equal at the solution)")
    r.add_argument("--frames", default=None, metavar="common|own",
                   help="statistics on the frames every model solved (common, the "
                        "default) or each model's own")


def _apply_trial_options(study, args):
    """The command line's --static, --marker-set, --side, --w and --frames, checked and
    set in the study's settings (the study's own checks then run as for a file)."""
    import os

    from solver.trials import TrialError
    from solver.trials.marker_sets import preset_names

    s = study.settings
    if getattr(args, "static", None):
        path = os.path.abspath(args.static)
        if not os.path.isfile(path):
            raise TrialError(args.static, "--static", "no such file (expected the static "
                             "trial's C3D or TRC file)")
        s["static"] = path
    if getattr(args, "marker_set", None):
        name = args.marker_set
        if os.path.isfile(name):
            s["marker_set"] = os.path.abspath(name)
        elif name.removeprefix("preset:") in preset_names():
            s["marker_set"] = "preset:" + name.removeprefix("preset:")
        else:
            raise TrialError(name, "--marker-set", "neither a marker-set file nor a preset; "
                             f"presets: {', '.join(preset_names())}")
    if getattr(args, "side", None) is not None:
        if args.side not in ("right", "left"):
            raise TrialError("", "--side", f"expected right or left, got {args.side!r}")
        s["side"] = args.side
    if getattr(args, "w", None) is not None:
        if args.w.strip().lower() == "auto":
            s["elastic"]["w"] = "auto"
        else:
            try:
                s["elastic"]["w"] = float(args.w)
            except ValueError:
                raise TrialError("", "--w", f"expected auto or a number, got {args.w!r}") \
                    from None
    if getattr(args, "frames", None) is not None:
        if args.frames not in ("common", "own"):
            raise TrialError("", "--frames", f"expected common or own, got {args.frames!r}")
        s["statistics"]["frames"] = args.frames
    study.check()


def _inspect(args):
    """``kneemko inspect``: load, condition, describe; a clear message on bad input."""
    import json
    from dataclasses import replace

    from solver.trials import TrialError
    from solver.trials import conditioning as cond
    from solver.trials.load import describe, format_description, load_trial

    try:
        trial = load_trial(args.file, marker_set=args.marker_set, side=args.side,
                           rate=args.rate)
        if args.static:
            static = load_trial(args.static, marker_set=args.marker_set, side=trial.side)
            trial = replace(trial, static=static)
        if args.reference:
            from solver.trials.poses_csv import read_poses_csv

            trial = replace(trial, reference=read_poses_csv(args.reference))
        if args.crop:
            trial = cond.crop_frames(trial, *args.crop)
        if args.between_events:
            trial = cond.crop_events(trial, *args.between_events)
        if args.fill_gaps:
            trial = cond.fill_gaps(trial, args.fill_gaps)
        if args.lowpass:
            trial = cond.lowpass(trial, args.lowpass)
    except TrialError as err:
        print(f"kneemko inspect: {err}", file=sys.stderr)
        return 1
    d = describe(trial)
    problem = None
    if trial.segment_of:
        from solver.trials.validate import validate_for_mko

        try:
            d["warnings"] += validate_for_mko(trial)
        except TrialError as err:
            problem = str(err)
    d["usable_for_mko"] = problem is None and bool(trial.segment_of)
    d["problem"] = problem
    print(json.dumps(d, indent=1) if args.json else format_description(d))
    if problem:
        print(f"kneemko inspect: {problem}", file=sys.stderr)
        return 1
    return 0


class _ProgressBar:
    """A one-line progress bar on stderr (only when it is a terminal)."""

    def __init__(self):
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, fraction, message):
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        if self.tty:
            bar = "#" * (pct // 4) + "." * (25 - pct // 4)
            sys.stderr.write(f"\r[{bar}] {pct:3d}% {message[:50]:<50}")
            sys.stderr.flush()
        elif pct // 10 != self.last // 10:
            sys.stderr.write(f"{pct:3d}% {message}\n")
        self.last = pct

    def close(self):
        if self.tty:
            sys.stderr.write("\n")


def _load_study(path):
    from solver.study.study_file import Study

    return Study.load(path) if path.lower().endswith(".json") else Study.for_trial(path)


def _results_folder(study, given, option):
    """The results folder to use (given, or beside the study) and a check it may be written.

    The default place is refused, naming ``option``, where it is not writable (a
    read-only share): the user then chooses a folder with ``option``.
    """
    import os

    from solver.study.results import check_results_folder, default_results_folder

    folder = os.path.abspath(given) if given else default_results_folder(study)
    check_results_folder(folder, option)
    return folder


def _is_multi_input(inputs):
    """Whether ``kneemko run``'s inputs are several trials (files, a folder, ``trials``)."""
    import os

    if len(inputs) > 1 or os.path.isdir(inputs[0]):
        return True
    if not inputs[0].lower().endswith(".json"):
        return False
    from solver.files import read_json
    from solver.study.study_file import MAX_FILE_BYTES, is_multi_trial
    from solver.trials import TrialError

    try:
        return is_multi_trial(read_json(inputs[0], "study file", max_bytes=MAX_FILE_BYTES))
    except TrialError:
        return False  # the single-trial path reports it as it always has


def _multi_entries(args, inputs):
    """The trials of several inputs and the default results folder."""
    import os

    from solver.files import safe_file_name
    from solver.study.multi_trial import from_files, from_folder, load_multi_trial
    from solver.study.results import RESULTS_FOLDER
    from solver.trials import TrialError

    if getattr(args, "static", None):
        raise TrialError(args.static, "--static", "one static trial cannot serve several "
                         "trials; pair statics with their trials in a study file "
                         "(\"trials\": [{\"trial\": ..., \"static\": ...}])")
    first = os.path.abspath(inputs[0])
    if len(inputs) == 1 and os.path.isdir(first):
        entries = from_folder(first)
        name = os.path.basename(first.rstrip(os.sep)) or "trials"
        where = first
    elif len(inputs) == 1:
        entries = load_multi_trial(first)
        from solver.files import read_json

        doc = read_json(first, "study file")
        name = doc.get("name") or os.path.splitext(os.path.basename(first))[0]
        where = os.path.dirname(first)
    else:
        for p in inputs:
            if os.path.isdir(p) or p.lower().endswith(".json"):
                raise TrialError(p, "INPUT", "several inputs must all be trial files; give "
                                 "a folder or a study file alone")
        entries = from_files(inputs)
        name = f"{len(entries)}_trials"
        where = os.path.dirname(first)
    default = os.path.join(where, RESULTS_FOLDER, safe_file_name(name, "results"))
    return entries, name, default


def _run_multi(args, inputs, configure):
    """``kneemko run`` of several trials (:mod:`solver.study.multi_trial`)."""
    import json
    import os

    from solver.files import safe_file_name
    from solver.solve import SolveCancelled
    from solver.study.multi_trial import run_many, task_table
    from solver.study.results import check_results_folder, write_multi_results
    from solver.trials import TrialError

    try:
        entries, name, default = _multi_entries(args, inputs)
        for e in entries:
            configure(e.study)
        if args.workers is not None and args.workers < 1:
            raise TrialError("", "--workers", f"expected an integer >= 1, got {args.workers}")
        workers = args.workers or os.cpu_count() or 1
        out = os.path.abspath(args.out) if args.out else default
        check_results_folder(out, "--out")
        bar = _ProgressBar()
        try:
            res = run_many(entries, workers=workers, scheduler=args.scheduler, progress=bar,
                           name=name)
        finally:
            bar.close()
        if not res.trials:
            raise TrialError("", "trials", "no trial completed; nothing was written: "
                             + "; ".join(f"{n}: {m}" for n, m in res.errors.items()))
        folder = write_multi_results(res, out, "--out")
    except (TrialError, ValueError) as err:
        print(f"kneemko {args.command}: {err}", file=sys.stderr)
        return 1
    except SolveCancelled:
        print(f"kneemko {args.command}: cancelled", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"kneemko {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    pooled = res.pooled().get("all") or {"statistics": {}, "trials": []}
    if args.json:
        trials = {}
        for n in res.order:
            if n in res.trials:
                r = res.trials[n]
                trials[n] = {"compared_with": r.compared_with, "basis": r.basis,
                             "labels": res.labels[n], "statistics": r.statistics(),
                             "converged_share": {c: float(run.result.converged.mean())
                                                 for c, run in r.runs.items()}}
                if r.sensitivity is not None:  # as sensitivity.json says it
                    trials[n]["sensitivity"] = {
                        "runs": len(r.sensitivity.U_runs),
                        "converged_share": r.sensitivity.converged_share,
                        "max_sd": r.sensitivity.max_sd(),
                        "results": os.path.join(folder, "trials", safe_file_name(n, "trial"),
                                                "sensitivity.json")}
            else:
                trials[n] = {"labels": res.labels[n], "error": res.errors[n]}
        print(json.dumps({"trials": trials,
                          "pooled": {"trials": pooled["trials"],
                                     "statistics": pooled["statistics"],
                                     "by_task": res.pooled("task"),
                                     "by_subject": res.pooled("subject")},
                          "table_by_task": task_table(res), "workers": res.workers,
                          "elapsed_s": res.elapsed_s, "results": folder},
                         indent=1, default=_json_default))
    else:
        print(f"results written to {folder}")
        for n in res.order:
            sens = n in res.trials and res.trials[n].sensitivity
            print(f"  {n}: " + ("ok" if n in res.trials else f"FAILED: {res.errors[n]}")
                  + (f" ({len(sens.U_runs)} sensitivity runs)" if sens else ""))
        for code, cells in pooled["statistics"].items():
            ef = cells["EF"]
            print(f"  pooled {code:<14} EF bias {ef['bias']:.2f} deg, 1.96 sd "
                  f"{1.96 * ef['sd']:.2f} deg over {ef['n']} frames")
    for n, msg in res.errors.items():
        print(f"kneemko {args.command}: {n}: {msg}", file=sys.stderr)
    return 1 if res.errors else 0


def _configure(study, args):
    """The command line's settings over a study's (``run``, ``sensitivity``, ``sweep-w``):
    --models, --rate, the trial options, the analyses and their sizes; checked."""
    from solver.joint_models import MODELS
    from solver.trials import TrialError

    s = study.settings
    if args.models and args.models != "all":
        models = [m.strip() for m in args.models.split(",") if m.strip()]
        bad = [m for m in models if m not in MODELS]
        if bad:
            raise TrialError("", "--models", f"unknown model(s) {', '.join(bad)}; expected "
                             f"{', '.join(MODELS)}")
        s["models"] = models
    elif args.models == "all":
        s["models"] = list(MODELS)
    if args.rate is not None:
        s["rate"] = args.rate
    _apply_trial_options(study, args)
    if args.command == "sensitivity":
        s["sensitivity"]["enabled"] = True
    if getattr(args, "sensitivity", None) is not None:  # run --sensitivity N
        s["sensitivity"].update(enabled=True, runs=args.sensitivity)
    if args.command == "sweep-w":
        s["w_sweep"]["enabled"] = True
    for key, val in (("runs", args.runs), ("seed", args.seed),
                     ("candidates", args.candidates)):
        if val is not None:
            s["sensitivity"][key] = val
    if args.w_range:
        s["w_sweep"].update(lo=args.w_range[0], hi=args.w_range[1], n=int(args.w_range[2]))
    if (s["sensitivity"]["enabled"] or s["w_sweep"]["enabled"]) and \
            "elastic" not in s["models"]:
        s["models"].append("elastic")


def _run(args):
    """``kneemko run`` / ``sensitivity`` / ``sweep-w``.

    Results go to ``--out`` or beside the study file (``kneemko_results/<name>``), never
    over a user's files (:func:`solver.study.results.write_results`); the folder is
    checked before the study is run, and the path written is printed.
    """
    import json

    from solver.solve import SolveCancelled
    from solver.study.results import write_results
    from solver.study.run import run_study
    from solver.trials import TrialError

    if isinstance(args.study, list):  # kneemko run INPUT...
        if _is_multi_input(args.study):
            return _run_multi(args, args.study, lambda st: _configure(st, args))
        args.study = args.study[0]
    try:
        study = _load_study(args.study)
        _configure(study, args)
        out = _results_folder(study, args.out, "--out")
        bar = _ProgressBar()
        try:
            results = run_study(study, progress=bar)
        finally:
            bar.close()
        folder = write_results(results, out, "--out")
    except (TrialError, ValueError) as err:
        print(f"kneemko {args.command}: {err}", file=sys.stderr)
        return 1
    except SolveCancelled:
        print(f"kneemko {args.command}: cancelled", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"kneemko {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps({"compared_with": results.compared_with,
                          "basis": results.basis, "method": results.method,
                          "statistics": results.statistics(),
                          "converged_share": {c: float(r.result.converged.mean())
                                              for c, r in results.runs.items()},
                          "results": folder}, indent=1, default=_json_default))
    else:
        print(f"results written to {folder}")
        for note in results.notes:
            print(f"  note: {note}")
        for code, run in results.runs.items():
            conv = run.result.converged.mean()
            line = f"  {code:<14} converged {100 * conv:5.1f}%"
            if run.summary:
                ro, di = run.summary["rotations"], run.summary["displacements"]
                line += (f"  |bias| {ro['mean_abs_bias']:.2f} deg {di['mean_abs_bias']:.2f} mm"
                         f"  RMSE {ro['mean_rmse']:.2f} deg {di['mean_rmse']:.2f} mm"
                         f"  (vs {results.compared_with})")
            print(line)
    return 0


def _is_kneemko_report(path):
    """Whether an existing file is a report KneeMKO wrote (it may then be replaced).

    HTML reports end with "<p>Generated by KneeMKO"; PDF reports name KneeMKO as
    their creator in the document information (Qt writes it in UTF-16).
    """
    import os

    if not os.path.isfile(path):  # a FIFO or a device would block or never end
        return False
    try:
        with open(path, "rb") as fh:
            data = fh.read(64 * 1024 * 1024)
    except OSError:
        return False
    if path.lower().endswith(".html"):
        return b"<p>Generated by KneeMKO" in data
    return data.startswith(b"%PDF") and (
        b"/Creator (\xfe\xff" + "KneeMKO".encode("utf-16-be") in data
        or b"/Creator (KneeMKO" in data)


def _check_report_path(path):
    """Refuse, before any work, a report path that cannot or may not be written."""
    import os

    from solver.trials import TrialError

    if not path.lower().endswith((".pdf", ".html")):
        raise TrialError(path, "-o", "the report must end in .pdf or .html")
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise TrialError(path, "-o", "is a folder; give the report's file name (.pdf or .html)")
    if not os.path.isdir(folder):
        raise TrialError(path, "-o", f"the folder {folder} does not exist")
    from solver.files import may_write

    if not may_write(folder):
        raise TrialError(path, "-o", f"{folder} is not writable; choose another -o")
    if os.path.lexists(path) and not _is_kneemko_report(path):
        raise TrialError(path, "-o", "a file that is not a KneeMKO report is never "
                         "overwritten; choose another -o (or move the file)")


def _report_folder(args):
    """The results folder ``kneemko report`` reports on, written first when missing.

    ``STUDY`` may itself be a results folder (of one trial or of several); ``--results``
    naming a multi-trial results folder is used as it is; a multi-trial input (a study
    with "trials", a folder of trials) is run with ``run_many`` in this process when its
    results are missing, as a single study is with ``run_study``.
    """
    import os

    from solver.study.multi_results_reader import is_multi_results
    from solver.study.results import read_marker, write_results
    from solver.study.run import run_study
    from solver.trials import TrialError

    given = os.path.abspath(args.study)
    if args.results and is_multi_results(args.results):
        return os.path.abspath(args.results)
    if os.path.isdir(given) and read_marker(given) is not None and (
            is_multi_results(given) or os.path.exists(os.path.join(given, "statistics.json"))):
        return given  # a results folder itself
    if _is_multi_input([args.study]):
        from solver.study.multi_trial import run_many
        from solver.study.results import check_results_folder, write_multi_results

        entries, name, default = _multi_entries(args, [args.study])
        folder = os.path.abspath(args.results) if args.results else default
        if not is_multi_results(folder):
            check_results_folder(folder, "--results")
            for e in entries:
                _apply_trial_options(e.study, args)
            bar = _ProgressBar()
            try:
                res = run_many(entries, workers=1, progress=bar, name=name)
            finally:
                bar.close()
            if not res.trials:
                raise TrialError("", "trials", "no trial completed; nothing was written: "
                                 + "; ".join(f"{n}: {m}" for n, m in res.errors.items()))
            write_multi_results(res, folder, "--results")
            print(f"results written to {folder}")
        return folder
    study = _load_study(args.study)
    _apply_trial_options(study, args)
    if args.results:
        folder = os.path.abspath(args.results)
    else:
        from solver.study.results import default_results_folder

        folder = default_results_folder(study)
    if not os.path.exists(os.path.join(folder, "statistics.json")):
        _results_folder(study, folder, "--results")
        bar = _ProgressBar()
        try:
            results = run_study(study, progress=bar)
        finally:
            bar.close()
        write_results(results, folder, "--results")
        print(f"results written to {folder}")
    return folder


def _report(args):
    """``kneemko report``: from the results folder, running the study only if missing.

    Without ``--results`` the results are those ``kneemko run`` writes by default
    (beside the study file); when missing they are computed and written there. A
    multi-trial study (or its results folder) gives one report of all its trials.
    An existing ``-o`` file is replaced only if it is a KneeMKO report.
    """
    import os

    from solver.solve import SolveCancelled
    from solver.trials import TrialError

    try:
        _check_report_path(args.output)
        folder = _report_folder(args)
        from app.report import write_report

        try:
            path = os.path.abspath(write_report(folder, args.output))
        except OSError as err:
            raise TrialError(args.output, "-o", f"cannot write the report "
                             f"({err.strerror or err}); nothing was written") from None
    except (TrialError, ValueError) as err:
        print(f"kneemko report: {err}", file=sys.stderr)
        return 1
    except SolveCancelled:
        print("kneemko report: cancelled; no report was written", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("kneemko report: interrupted; no report was written", file=sys.stderr)
        return 130
    print(f"report written to {path}")
    return 0


def _json_default(o):
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o))


SUBCOMMANDS = ("bench", "inspect", "run", "sensitivity", "sweep-w", "report", "demo")


def main(argv=None):
    """Entry point of the ``kneemko`` console script.

    ``kneemko`` alone, or followed by a file or GUI options, opens the application;
    the headless verbs are subcommands.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] and argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help",
                                                                     "--version"):
        from app.main import run_gui

        return run_gui(argv)
    args = _parser().parse_args(argv)
    if args.command == "bench":
        from solver.bench import run_bench
        from solver.joint_models import MODELS

        models = None if args.models == "all" else args.models.split(",")
        unknown = [m for m in models or [] if m not in MODELS]
        if unknown:
            print(f"kneemko bench: unknown model(s) {', '.join(unknown)}; expected "
                  f"{', '.join(MODELS)}", file=sys.stderr)
            return 2
        if args.gui_load < 0 or args.gui_load > 16:
            print("kneemko bench: --gui-load must be from 0 to 16", file=sys.stderr)
            return 2
        if min(args.frames, args.baseline_frames, args.repeats) < 1:
            print("kneemko bench: --frames, --baseline-frames and --repeats must be >= 1",
                  file=sys.stderr)
            return 2
        run_bench(models, as_json=args.json, frames=args.frames,
                  baseline_frames=min(args.baseline_frames, args.frames), repeats=args.repeats,
                  study=not args.no_study, gui=not args.no_gui, real=not args.no_real,
                  gui_load=args.gui_load)
        return 0
    if args.command == "inspect":
        return _inspect(args)
    if args.command in ("run", "sensitivity", "sweep-w"):
        return _run(args)
    if args.command == "report":
        return _report(args)
    if args.command == "demo":
        from solver.synthetic.demo import demo_main

        return demo_main(args.out)
    from app.main import run_gui

    return run_gui([])


if __name__ == "__main__":
    sys.exit(main())
