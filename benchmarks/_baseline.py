"""The plant and closed loop before the batched kernel, loaded beside the current code.

The benchmarks print ratios against the old path run in the same process, alternated with
the new one. The old path is the code itself at a git revision (by default the parent of
the commit that added ``ocp_crane/kernel.py``): its ``ocp_crane/plant.py`` and
``studies/run/simulation.py`` are read with ``git show`` and executed as the modules
``ocp_crane._baseline_plant`` and ``studies.run._baseline_simulation`` (their relative
imports resolve to today's package: the model, the controllers, the results are shared).

:func:`legacy_pipeline` swaps them into the campaign pipeline (the plant cache, the closed
loop of :func:`studies.run.batch.simulate_runs` and the scenario set-up) for a ``with``
block.
"""

from __future__ import annotations

import contextlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _git(*args) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout


def default_revision() -> str:
    """The parent of the commit that added the kernel (the code the kernel replaced)."""
    added = _git("log", "--diff-filter=A", "--format=%H", "--", "ocp_crane/kernel.py").split()
    if not added:
        raise RuntimeError("no commit adds ocp_crane/kernel.py: give the baseline revision")
    return added[-1] + "^"


def load_module(name: str, package: str, rev: str, path: str):
    """The file ``path`` of revision ``rev`` executed as the module ``name`` of ``package`` (its relative imports
    resolve to today's package)."""
    source = _git("show", f"{rev}:{path}")
    spec = importlib.util.spec_from_loader(name, loader=None)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = package
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(source, f"{rev}:{path}", "exec"), module.__dict__)
    return module


class Baseline:
    """The old plant module and closed loop of revision ``rev``.

    Attributes
    ----------
    revision : str
        The commit (full hash).
    plant : module
        Its ``ocp_crane/plant.py``: ``plant.Plant`` is the old stepper.
    simulation : module
        Its ``studies/run/simulation.py``: ``simulation.closed_loop``.
    """

    def __init__(self, rev: str | None = None):
        rev = rev or default_revision()
        self.revision = _git("rev-parse", rev).strip()
        self.plant = load_module("ocp_crane._baseline_plant", "ocp_crane", self.revision, "ocp_crane/plant.py")
        self.simulation = load_module("studies.run._baseline_simulation", "studies.run", self.revision,
                                "studies/run/simulation.py")
        from studies.run.batch import PlantCache

        made = []

        class _Old(self.plant.Plant):
            def prepare(self, params):  # the set-up as it was: one parameter vector per draw
                return np.stack([self.param_vector(p) for p in params])

        class _Cache(PlantCache):
            @staticmethod
            def _new(nominal, dt, method, substeps, thread):
                from ocp_crane import CraneModel

                made.append(_Old(CraneModel(nominal), dt=dt, method=method, substeps=substeps))
                return made[-1]

        self.plants, self._made = _Cache(), made

    def clear_set_up(self) -> None:
        """Forget every old plant's per-draw set-up (matrix exponentials and their batch)."""
        for plant in self._made:
            plant._etd_cache.clear()
            plant._local.__dict__.clear()

    @contextlib.contextmanager
    def legacy_pipeline(self):
        """The campaign pipeline on the old plants and closed loop inside the block (the chunk's
        plant from :attr:`plants`, its set-up one vector per draw, the old ``closed_loop``)."""
        from studies.run import batch, pipeline

        old = self.simulation.closed_loop

        def closed_loop(*args, information="preview", **kwargs):  # the old loop had no information setting
            return old(*args, **kwargs)

        saved = batch.closed_loop, pipeline.PLANTS
        batch.closed_loop, pipeline.PLANTS = closed_loop, self.plants
        try:
            yield
        finally:
            batch.closed_loop, pipeline.PLANTS = saved
