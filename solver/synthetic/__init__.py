"""Synthetic trials: known-answer poses for tests and benchmarks (poses), task templates
(tasks), the soft tissue artefact model (sta), the realistic trial generator
(generator) and the bundled demo study (demo)."""

from .demo import demo_main, make_demo
from .generator import GeneratedTrial, GeneratorSettings, U_from_bone_frames, generate_trial
from .poses import SyntheticTrial, make_trial
from .tasks import TASKS, TaskTemplate

__all__ = ["SyntheticTrial", "make_trial", "GeneratedTrial", "GeneratorSettings",
           "U_from_bone_frames", "generate_trial", "TASKS", "TaskTemplate", "make_demo",
           "demo_main"]
