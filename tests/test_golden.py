"""Golden values written before the pipeline refactoring, checked to the bit after it.

``tests/golden/make_golden.py`` wrote them; a change of any value means the pipeline no longer
computes what it computed (a deliberate change of the physics or a controller regenerates them,
saying why in the commit).
"""

import json
from pathlib import Path

from golden.make_golden import CONTROLLERS, N_SEEDS, SCENARIOS, example_hashes, rows_of

HERE = Path(__file__).resolve().parent / "golden"


def test_example_config_hashes_unchanged():
    assert example_hashes() == json.loads((HERE / "config_hashes.json").read_text())


def test_run_study_grid_metrics_to_the_bit():
    from studies import run_study

    expected = json.loads((HERE / "run_study_grid.json").read_text())
    study = run_study(list(CONTROLLERS), list(SCENARIOS), n_seeds=N_SEEDS, progress=False)
    got = rows_of(study)
    assert len(got) == len(expected) == len(CONTROLLERS) * len(SCENARIOS) * N_SEEDS
    for g, e in zip(got, expected):
        # a metric added since is a new column; every pinned one must be there, to the bit
        assert set(e) <= set(g), f"columns missing: {sorted(set(e) - set(g))}"
        assert {k: g[k] for k in e} == e, f"{e['controller']} on {e['scenario']} seed {e['seed_index']}"
