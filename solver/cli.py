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
    return p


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
    from app.main import run_gui

    return run_gui(argv or [])


if __name__ == "__main__":
    sys.exit(main())
