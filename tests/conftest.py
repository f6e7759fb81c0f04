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


def pytest_collection_modifyitems(config, items):
    """``slow`` tests run only when selected (``-m slow``), as the README says."""
    if "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow: run with -m slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
