"""Write the golden values of ``test_golden.py`` (run once, before a refactoring; commit the output).

    python tests/golden/make_golden.py

The values pin the pipeline to the bit: any refactoring of the runner, the campaign or the
scenarios must reproduce them exactly (floats are stored as ``float.hex``).
"""

import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent

#: The fixed grid: every controller but NMPC, three scenarios, two seeds.
CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
SCENARIOS = ("none-v1", "random-v1", "switch-low-v1")
N_SEEDS = 2


def encode(value):
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, (int, str)) or value is None:
        return value
    try:
        return float(value).hex()
    except (TypeError, ValueError):
        return str(value)


#: Columns that measure wall-clock time, not the computation: left out of the comparison.
TIMING = ("compute_time_mean", "compute_time_max", "deadline_miss_fraction")


def rows_of(study):
    return [{k: encode(v) for k, v in row.items() if k not in TIMING} for row in study.runs.to_dict("records")]


def study_rows():
    from studies import run_study

    study = run_study(list(CONTROLLERS), list(SCENARIOS), n_seeds=N_SEEDS, progress=False)
    return rows_of(study)


def example_hashes():
    from studies.experiment.studyfile import load_study_file

    return {p.name: load_study_file(p).campaign.config_hash for p in sorted((ROOT / "examples").glob("*.toml"))
            if not p.name.startswith("tune_")}  # tuning files are not study files


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    (HERE / "run_study_grid.json").write_text(json.dumps(study_rows(), indent=1) + "\n")
    (HERE / "config_hashes.json").write_text(json.dumps(example_hashes(), indent=1) + "\n")
    print("written", HERE)
