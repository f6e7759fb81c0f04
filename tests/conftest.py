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
