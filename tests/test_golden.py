"""Golden values of the pipeline, compared with stated, measured tolerances (tests/golden/).

``tests/golden/make_golden.py`` wrote them (``--tolerances`` measured the cross-kernel spread
that sets each metric's tolerance). Bits are not promised across machines: a well-posed run
must agree to its metric's ``rtol``; a sensitive run (one ulp moves it, NN-SMC's default limit
cycle) to its own measured spread. A deliberate change of the physics or a controller
regenerates them, saying why in the commit.
"""

import copy
import json
from pathlib import Path

import pytest

from golden.make_golden import decode, example_hashes, mismatches

HERE = Path(__file__).resolve().parent / "golden"
TOLERANCES = json.loads((HERE / "tolerances.json").read_text())


def test_example_config_hashes_unchanged():
    assert example_hashes() == json.loads((HERE / "config_hashes.json").read_text())


@pytest.fixture(scope="module")
def expected():
    return json.loads((HERE / "run_study_grid.json").read_text())


def test_run_study_grid_within_the_golden_tolerances(golden_rows, expected):
    assert not mismatches(golden_rows, expected, TOLERANCES), "\n".join(mismatches(golden_rows, expected,
                                                                                    TOLERANCES)[:20])
    assert any(r.get("sensitive") for r in expected) and not all(r.get("sensitive") for r in expected)


def test_a_difference_beyond_the_tolerance_fails(golden_rows, expected):
    got = copy.deepcopy(golden_rows)
    i = next(i for i, r in enumerate(got) if not r.get("sensitive"))
    tol = TOLERANCES["rtol"]["mse"]
    value = decode(expected[i]["mse"])
    got[i]["mse"] = (value * (1 + tol / 4)).hex()
    assert not mismatches(got, expected, TOLERANCES)
    got[i]["mse"] = (value * (1 + 4 * tol)).hex()
    found = mismatches(got, expected, TOLERANCES)
    assert len(found) == 1 and "mse" in found[0] and expected[i]["controller"] in found[0]


def test_a_sensitive_run_is_compared_with_its_spread_not_its_bits(golden_rows, expected):
    """NN-SMC's default limit cycle moves by tens of per cent from one ulp: its tolerance is its
    spread (a few per cent of MSE pass), while its status, its flag and finiteness must hold."""
    got = copy.deepcopy(golden_rows)
    i = next(i for i, r in enumerate(got) if r.get("sensitive"))
    assert expected[i]["controller"] == "nnsmc" and decode(expected[i]["sensitivity"]) > 1e-3
    value = decode(expected[i]["mse"])
    got[i]["mse"] = (value * 1.05).hex()  # beyond any well-posed tolerance, within its spread
    assert not mismatches(got, expected, TOLERANCES)
    for bad in ("inf", "nan"):
        got[i]["mse"] = bad
        assert len(mismatches(got, expected, TOLERANCES)) == 1
    got[i]["mse"] = expected[i]["mse"]
    got[i]["sensitive"] = False
    assert any("sensitive" in m for m in mismatches(got, expected, TOLERANCES))
