"""The knee models on the shared ISB trials in three configurations (issue 10's table).

BEFORE: functional knee centre, Walker's absolute coupling curves, the parallel
mechanisms calibrated at the trial-mean pose, each model scored on its own frames.
CENTRE: the same with the knee centre of today's default ("auto": mid-epicondyles where
the file has LE and ME, functional otherwise), to separate the knee-centre change.
AFTER: today's defaults (coupling through the calibration pose, parallel "range"
calibration, every model scored on the frames all of them solved).

Each cell: bias / RMSE against the reference (deg, mm; angle differences wrapped to
(-180, 180]); "conv" is converged frames / frames. Printed as Markdown, with R2017's
envelope (METHOD Section 8) beside it.

Usage: ``.venv/bin/python benchmarks/issue10_table.py [DATA_FOLDER]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from solver.kinematics import DOF_NAMES
from solver.study.run import prepare, run_study
from solver.study.study_file import ALL_MODELS, Study

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "data" / "isb_sta"
CONFIGS = {
    "BEFORE": {"model_building": {"knee_centre": "functional"},
               "coupling": {"curves": "absolute"}, "parallel": {"calibration": "mean"},
               "statistics": {"frames": "own"}},
    "CENTRE": {"coupling": {"curves": "absolute"}, "parallel": {"calibration": "mean"},
               "statistics": {"frames": "own"}},
    "AFTER": {},
}
ENVELOPE = ("R2017 envelope (all tasks and models): bias -10.2..13.2 deg (rotations), "
            "-10.2..7.2 mm (displacements); 1.96 sd up to 14.8 deg / 11.1 mm")


def main(folder=DEFAULT):
    files = sorted(Path(folder).glob("*.mat"))
    if not files:
        sys.exit(f"no ISB .mat trials in {folder}")
    print(ENVELOPE + "\n")
    print("| trial | model | config | conv | " + " | ".join(DOF_NAMES) + " |")
    print("|---|---|---|---|" + "---|" * len(DOF_NAMES))
    for f in files:
        results = {}
        for name, over in CONFIGS.items():
            study = Study.for_trial(f, **over)
            results[name] = run_study(study, prepared=prepare(study))
        for code in ALL_MODELS:
            for name, r in results.items():
                run = r.runs[code]
                cells = " | ".join(f"{a.bias:+.1f} / {a.rmse:.1f}"
                                   for a in (run.agreement[d] for d in DOF_NAMES))
                conv = f"{int(run.result.converged.sum())}/{len(run.result.converged)}"
                if name == "AFTER" and r.basis.get("left_out", {}).get(code):
                    conv += f" (-{r.basis['left_out'][code]})"
                centre = r.method["knee_centre"]["used"][:4]
                print(f"| {f.stem.replace('dataSample_', '')} | {code} | {name} ({centre}) "
                      f"| {conv} | {cells} |")


if __name__ == "__main__":
    main(*sys.argv[1:2])
