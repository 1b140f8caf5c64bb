"""Agents for sar_gym: PPO (stable-baselines3) against the paper's analytic controller.

| package or module | role |
|---|---|
| :mod:`agents.training` | building and training a model: the rl-zoo3 config, the PPO factory, the |
| | variants (residual, robust, Lagrangian), the per-rod policy, checkpoints, a run's files |
| :mod:`agents.evaluation` | running and scoring policies on held-out episodes: the policies' one |
| | ``predict``, episodes and metrics, the gain search, the fair comparison, reports, the |
| | robustness figure |
| :mod:`agents.studies` | many runs, aggregated: the multi-seed study, its trials, the rliable |
| | statistics and the study's outputs, the zero-shot transfer study |
| :mod:`agents.distributed` | Ray (the ``distributed`` extra): the study's trials as Ray Tune |
| | trials, RLlib training |
| :mod:`agents.cli` | one error path for every CLI: ``prog: error: ...``, exit status 2 |
| :mod:`agents.progress` | what the long waits print on stderr: a phase line, then a bar |
| :mod:`agents.seeds` | every seed range (training, tuning, validation, evaluation), disjoint |
| :mod:`agents.evaluate` | ``python -m agents.evaluate``, whose code is |
| | :mod:`agents.evaluation.evaluate` |
| :mod:`agents.study` | ``python -m agents.study``, whose code is :mod:`agents.studies.study` |
| :mod:`agents.transfer` | ``python -m agents.transfer``, whose code is |
| | :mod:`agents.studies.transfer` |
| :mod:`agents.rllib` | ``python -m agents.rllib``, whose code is :mod:`agents.distributed.rllib` |

The names the modules had before the subpackages (``agents.ppo``, ``agents.rod_policy``, ...)
still import, each as the module it became (the same object): committed ``model.zip`` files
pickle ``agents.rod_policy.RodPolicy`` by that name, and user ymls may name
``agents.residual.ResidualActionWrapper``. Code in this repository uses the new names
(tests/test_layout.py).
"""

import importlib
import importlib.abc
import importlib.util
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

# old name -> the module it became
MOVED = {
    "agents.ppo": "agents.training.ppo",
    "agents.residual": "agents.training.residual",
    "agents.variants": "agents.training.variants",
    "agents.lagrangian": "agents.training.lagrangian",
    "agents.callbacks": "agents.training.callbacks",
    "agents.resume": "agents.training.resume",
    "agents.kwargs_parser": "agents.training.kwargs_parser",
    "agents.rod_policy": "agents.training.rod_policy",
    "agents.artifacts": "agents.training.artifacts",
    "agents.comparison": "agents.evaluation.comparison",
    "agents.episodes": "agents.evaluation.episodes",
    "agents.policies": "agents.evaluation.policies",
    "agents.report": "agents.evaluation.report",
    "agents.robustness": "agents.evaluation.robustness",
    "agents.tuning": "agents.evaluation.tuning",
    "agents.trials": "agents.studies.trials",
    "agents.aggregate": "agents.studies.aggregate",
    "agents.study_report": "agents.studies.study_report",
    "agents.tune_backend": "agents.distributed.tune_backend",
}


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Imports an old name as the moved module itself, so that it runs once, under its new
    name, and both names give the same classes (a pickle's and the code's)."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: ModuleSpec) -> ModuleType:
        module = importlib.import_module(MOVED[spec.name])
        spec.loader_state = module.__spec__  # importlib overwrites __spec__: restored below
        return module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = module.__spec__.loader_state  # already run, under its new name


# First: an editable install's finder maps every module to its file, the old names included
# until it is reinstalled, and would otherwise claim them for files that are gone.
if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _MovedFinder())
