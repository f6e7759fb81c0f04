"""Shared factories. Building a model is cheap; compiling a plant is cached on disk."""

import dataclasses

import pytest

from ocp_crane import CraneModel, CraneParams, Plant


@pytest.fixture(scope="session")
def params():
    return CraneParams()


@pytest.fixture(scope="session")
def model(params):
    return CraneModel(params)


@pytest.fixture(scope="session")
def consistent_model(params):
    return CraneModel(dataclasses.replace(params, model="consistent"))


@pytest.fixture(scope="session")
def plant(model):
    return Plant(model, dt=0.1)


@pytest.fixture(scope="session")
def consistent_plant(consistent_model):
    return Plant(consistent_model, dt=0.1)


#: Markers whose tests run only when selected (``-m slow``, ``-m docs``): the default suite stays
#: small (README); ``.ci/run`` runs the default suite, then ``-m docs``.
OPT_IN_MARKERS = ("slow", "docs")


def pytest_collection_modifyitems(config, items):
    """``slow`` and ``docs`` tests run only when their marker is selected (``-m slow``, ``-m docs``)."""
    selected = config.getoption("-m") or ""
    for marker in OPT_IN_MARKERS:
        if marker in selected:
            continue
        skip = pytest.mark.skip(reason=f"{marker}: run with -m {marker}")
        for item in items:
            if marker in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def golden_study():
    """The golden grid (tests/golden/make_golden.py), run once per session for every module that needs it."""
    from golden.make_golden import CONTROLLERS, N_SEEDS, SCENARIOS
    from studies import run_study

    return run_study(list(CONTROLLERS), list(SCENARIOS), n_seeds=N_SEEDS, progress=False, sensitivity=True)


@pytest.fixture(scope="session")
def golden_rows(golden_study):
    from golden.make_golden import rows_of

    return rows_of(golden_study)


#: What the "importing X does not import Y" checks look for.
WATCHED_MODULES = ("torch", "controllers.proposed", "gymnasium", "xarray", "control")

_IMPORT_PROBE = r"""
import json, sys
WATCHED = {watched!r}
out = {{}}
def seen(step):
    out[step] = sorted(m for m in WATCHED if m in sys.modules)
import ocp_crane
ocp_crane.CraneModel()
seen("ocp_crane")
import controllers
seen("controllers")
import studies
seen("studies")
controllers.make_controller("lqr")
seen("lqr")
try:
    import gymnasium
except ImportError:
    out["gym_prefix"] = None
else:
    out["gym_prefix"] = gymnasium.make("studies.interop:OcpCrane/Track-low-v0").unwrapped.scenario.name
print(json.dumps(out))
"""


@pytest.fixture(scope="session")
def fresh_imports():
    """What one fresh interpreter holds after each step of importing the packages, in order.

    Steps (each imports more than the one before, so a module absent after a step is absent
    from a process that imported only that much): ``"ocp_crane"`` (imported and a
    ``CraneModel()`` built), ``"controllers"``, ``"studies"``, ``"lqr"`` (an LQR controller
    made): each maps to the sorted names of :data:`WATCHED_MODULES` loaded by then; ``"gym_prefix"``: the scenario name of
    ``gymnasium.make("studies.interop:OcpCrane/Track-low-v0")`` (``None`` without gymnasium).
    One interpreter serves every such check (tests/test_model.py, test_controllers.py,
    test_interop.py, test_lqr.py): a start costs about a second of CPU.
    """
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _IMPORT_PROBE.format(watched=WATCHED_MODULES)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
