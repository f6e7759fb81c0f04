"""Throw hostile inputs at CraneParams, the gains classes and the study-file parser; count outcomes.

An input is *accepted* (and then, for CraneParams, must build a model with finite natural
frequencies), a *clear error* (our ValueError, one line, naming the class or file and the
field), or a *defect* (anything else: TypeError, OverflowError, RecursionError, a crash in
the model build, an unnamed message).

    python benchmarks/bench_hostile_inputs.py --examples 2000
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
import tomllib
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=2000, help="examples per target")
    args = ap.parse_args()
    import dataclasses

    import numpy as np
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    import test_fuzz as fz
    from ocp_crane import CraneModel, CraneParams
    from studies.experiment import StudyFileError, parse_study_file

    counts = {k: collections.Counter() for k in ("CraneParams", "gains", "study file")}
    defects = []
    cfg = settings(max_examples=args.examples, deadline=None, database=None,
                   suppress_health_check=list(HealthCheck))

    def record(target, outcome, detail=""):
        counts[target][outcome] += 1
        if outcome == "defect" and len(defects) < 10:
            defects.append(f"{target}: {detail}")

    @cfg
    @given(fz._plant_values)
    def params(kw):
        try:
            p = CraneParams(**kw)
        except ValueError as exc:
            named = str(exc).split(" ", 1)[0][len("CraneParams."):] in kw and "\n" not in str(exc)
            record("CraneParams", "clear error" if named else "defect", str(exc)[:120])
            return
        except Exception as exc:  # noqa: BLE001 - counting what escapes
            record("CraneParams", "defect", f"{type(exc).__name__}: {str(exc)[:100]}")
            return
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = CraneModel(p)
                ok = all(np.all(np.isfinite(m.natural_frequencies(t))) for t in ("free", "fixed"))
            record("CraneParams", "accepted" if ok else "defect", f"non-finite frequencies {kw}")
        except Exception as exc:  # noqa: BLE001
            record("CraneParams", "defect", f"model build {type(exc).__name__}: {str(exc)[:100]}")

    @cfg
    @given(cls=st.sampled_from(fz._gains_classes()), data=st.data())
    def gains(cls, data):
        names = [f.name for f in dataclasses.fields(cls)]
        chosen = data.draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
        kw = {n: data.draw(fz.hostile) for n in chosen}
        try:
            cls(**kw)
            record("gains", "accepted")
        except ValueError as exc:
            named = str(exc).startswith(cls.__name__ + ".") and "\n" not in str(exc)
            record("gains", "clear error" if named else "defect", str(exc)[:120])
        except Exception as exc:  # noqa: BLE001
            record("gains", "defect", f"{cls.__name__} {type(exc).__name__}: {str(exc)[:100]}")

    @cfg
    @given(slots=st.lists(st.sampled_from(fz._SLOTS), min_size=1, max_size=3, unique=True), data=st.data())
    def study(slots, data):
        doc = tomllib.loads(fz.GOOD)
        for table, key in slots:
            doc[table][key] = data.draw(fz.hostile)
        try:
            parse_study_file(doc, source="f.toml")
            record("study file", "accepted")
        except StudyFileError as exc:
            record("study file", "clear error" if "\n" not in str(exc) else "defect", str(exc)[:120])
        except Exception as exc:  # noqa: BLE001
            record("study file", "defect", f"{type(exc).__name__}: {str(exc)[:100]}")

    start = time.perf_counter()
    for fn in (params, gains, study):
        fn()
    total = collections.Counter()
    for target, c in counts.items():
        total.update(c)
        print(f"{target:<12} {sum(c.values()):>6} inputs: {c['accepted']:>5} accepted, {c['clear error']:>5} "
              f"clear errors, {c['defect']:>3} defects")
    print(f"{'total':<12} {sum(total.values()):>6} inputs: {total['accepted']:>5} accepted, "
          f"{total['clear error']:>5} clear errors, {total['defect']:>3} defects "
          f"({time.perf_counter() - start:.0f} s)")
    for d in defects:
        print("  defect:", d)


if __name__ == "__main__":
    main()
