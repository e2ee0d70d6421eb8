"""The ``kneemko`` command: the GUI with no arguments, headless verbs as subcommands."""

from __future__ import annotations

import argparse
import sys

from . import __version__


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
    i = sub.add_parser("inspect", help="print what a trial file contains")
    i.add_argument("file", help="C3D, ISB STA (.mat/.xml), TRC, or reference-pose CSV")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.add_argument("--marker-set", default=None, help="marker-set preset name or file")
    i.add_argument("--side", choices=("right", "left"), default=None)
    i.add_argument("--static", default=None, help="static (calibration) trial file")
    i.add_argument("--crop", nargs=2, type=int, metavar=("FIRST", "LAST"),
                   help="keep frames FIRST..LAST (0-based)")
    i.add_argument("--between-events", nargs=2, metavar=("START", "END"),
                   help="keep the frames between two events")
    i.add_argument("--fill-gaps", type=int, metavar="N", help="fill gaps up to N samples")
    i.add_argument("--lowpass", type=float, metavar="HZ",
                   help="zero-lag Butterworth low-pass cut-off")
    d = sub.add_parser("demo", help="regenerate the bundled demo study")
    d.add_argument("--out", required=True, help="output folder")
    return p


def _inspect(args):
    """``kneemko inspect``: load, condition, describe; a clear message on bad input."""
    import json
    from dataclasses import replace

    from .trials import TrialError
    from .trials import conditioning as cond
    from .trials.load import describe, format_description, load_trial

    try:
        trial = load_trial(args.file, marker_set=args.marker_set, side=args.side)
        if args.static:
            static = load_trial(args.static, marker_set=args.marker_set, side=trial.side)
            trial = replace(trial, static=static)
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
    print(json.dumps(d, indent=1) if args.json else format_description(d))
    return 0


def main(argv=None):
    """Entry point of the ``kneemko`` console script."""
    args = _parser().parse_args(argv)
    if args.command == "bench":
        from .bench import run_bench
        from .joint_models import MODELS

        models = None if args.models == "all" else args.models.split(",")
        unknown = [m for m in models or [] if m not in MODELS]
        if unknown:
            print(f"kneemko bench: unknown model(s) {', '.join(unknown)}; expected "
                  f"{', '.join(MODELS)}", file=sys.stderr)
            return 2
        if min(args.frames, args.baseline_frames, args.repeats) < 1:
            print("kneemko bench: --frames, --baseline-frames and --repeats must be >= 1",
                  file=sys.stderr)
            return 2
        run_bench(models, as_json=args.json, frames=args.frames,
                  baseline_frames=min(args.baseline_frames, args.frames), repeats=args.repeats)
        return 0
    if args.command == "inspect":
        return _inspect(args)
    if args.command == "demo":
        from .synthetic.demo import demo_main

        return demo_main(args.out)
    from app.main import run_gui

    return run_gui(argv or [])


if __name__ == "__main__":
    sys.exit(main())
