"""Property-based fuzz: any value gives success or our own ValueError naming the field.

CraneParams, every gains class and the study-file parser get hostile values (huge integers,
NaN, infinities, numpy scalars, strings, booleans, dates, nested containers); nothing may
escape as a TypeError, OverflowError or RecursionError, and every accepted CraneParams builds
a model whose natural frequencies are finite.
"""

import dataclasses
import datetime
import tomllib

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from ocp_crane import CraneModel, CraneParams  # noqa: E402
from ocp_crane.params import PARAMETER_RANGES  # noqa: E402
from studies.experiment import StudyFileError, parse_study_file  # noqa: E402

FAST = settings(max_examples=60, deadline=5000, suppress_health_check=[HealthCheck.too_slow], derandomize=True)

_hostile_scalar = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e15, max_value=1e15),
    st.integers(min_value=-10**6, max_value=10**6),
    st.sampled_from([10**400, -10**400, 2**63, 2**64 + 1, 10**30]),
    st.booleans(),
    st.text(max_size=8),
    st.none(),
    st.sampled_from([datetime.date(1979, 5, 27), b"\x00", 1j]),
    st.floats(min_value=-1e6, max_value=1e6).map(np.float32),
    st.floats(allow_nan=True, allow_infinity=True).map(np.float64),
    st.integers(min_value=-10**9, max_value=10**9).map(np.int64),
)
hostile = st.one_of(_hostile_scalar, st.lists(_hostile_scalar, max_size=6),
                    st.dictionaries(st.text(max_size=3), _hostile_scalar, max_size=3))


def _in_range(name):
    lo, hi, strict = PARAMETER_RANGES[name]
    lo = max(lo, 1e-9) if strict and lo == 0 else lo
    edges = st.sampled_from([lo, hi, (lo + hi) / 2])
    inside = st.floats(min_value=lo, max_value=hi, allow_nan=False)
    return st.one_of(edges, inside, inside.map(np.float64), edges.map(np.float32).filter(
        lambda v: lo <= float(v) <= hi and (float(v) > 0 or not strict)))


_valid_plant = st.fixed_dictionaries({}, optional={
    **{k: _in_range(k) for k in PARAMETER_RANGES},
    "n_modes": st.one_of(st.integers(1, 30), st.integers(1, 30).map(np.int64)),
    "model": st.sampled_from(["faithful", "consistent"]),
})
_mixed_plant = st.fixed_dictionaries({}, optional={
    **{k: st.one_of(_in_range(k), hostile) for k in PARAMETER_RANGES},
    "n_modes": st.one_of(st.integers(1, 30), st.integers(1, 30).map(np.int64), hostile),
    "n_quad": st.one_of(st.integers(1, 1200), hostile),
    "model": st.one_of(st.sampled_from(["faithful", "consistent"]), hostile),
})
#: Half the examples valid (every one must build), half with hostile values mixed in.
_plant_values = st.one_of(_valid_plant, _mixed_plant)


@FAST
@given(_plant_values)
def test_crane_params_accept_or_name_the_field_and_every_accepted_one_builds(kw):
    try:
        p = CraneParams(**kw)
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith("CraneParams.") and "\n" not in msg and len(msg) < 400, msg
        assert msg.split(" ", 1)[0][len("CraneParams."):] in kw, msg
        return
    model = CraneModel(p)
    for trolley in ("free", "fixed"):
        f = model.natural_frequencies(trolley)
        assert np.all(np.isfinite(f)), (kw, trolley, f)
    assert np.isfinite(model.max_frequency)


def _gains_classes():
    from controllers.hsmc import HsmcGains
    from controllers.lqr import LqrWeights
    from controllers.nmpc import NmpcOptions
    from controllers.nnsmc import NnSmcGains
    from controllers.pid import PidGains
    from controllers.proposed import ProposedGains

    return [PidGains, HsmcGains, NnSmcGains, LqrWeights, ProposedGains, NmpcOptions]


@FAST
@given(cls=st.sampled_from(_gains_classes()), data=st.data())
def test_gains_accept_or_name_the_field(cls, data):
    names = [f.name for f in dataclasses.fields(cls)]
    chosen = data.draw(st.lists(st.sampled_from(names), min_size=1, max_size=3, unique=True))
    kw = {n: data.draw(hostile) for n in chosen}
    try:
        g = cls(**kw)
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith(f"{cls.__name__}.") and "\n" not in msg and len(msg) < 400, msg
        assert msg.split(" ", 1)[0][len(cls.__name__) + 1:] in names, msg
        return
    for n in chosen:  # accepted: a plain, finite value of the documented kind
        v = getattr(g, n)
        assert not isinstance(v, (str, bytes)) or isinstance(dataclasses.fields(cls)[names.index(n)].default, str)
        if isinstance(v, float):
            assert np.isfinite(v) and abs(v) <= 1e12


GOOD = """
[study]
name = "t"
seed = 1
draws = 2
scenarios = ["random"]
metrics = ["mse"]
chunk_size = 1
duration = 2.0

[plant]
n_modes = 2

[parameters]
C_a = { low = 0.6, high = 1.0 }

[[controllers]]
name = "pid"

[[controllers]]
name = "lqr"
options = { integral = false }

[executor]
kind = "serial"

[statistics]
resamples = 200
"""

_SLOTS = [("study", "name"), ("study", "seed"), ("study", "draws"), ("study", "scenarios"), ("study", "metrics"),
          ("study", "chunk_size"), ("study", "duration"), ("study", "design"), ("study", "output"),
          ("study", "integrator"), ("plant", "n_modes"), ("plant", "EI"), ("plant", "model"),
          ("parameters", "C_a"), ("parameters", "EI"), ("executor", "kind"), ("executor", "workers"),
          ("executor", "address"), ("statistics", "resamples"), ("statistics", "confidence"),
          ("statistics", "claims"), ("statistics", "baseline"), ("statistics", "seed")]


@FAST
@given(slots=st.lists(st.sampled_from(_SLOTS), min_size=1, max_size=3, unique=True), data=st.data())
def test_study_file_parser_accepts_or_gives_one_line(slots, data):
    doc = tomllib.loads(GOOD)
    keys = []
    for table, key in slots:
        doc[table][key] = data.draw(hostile)
        keys.append(key)
    ctrl = data.draw(st.sampled_from([None, "gains", "options"]))
    if ctrl:
        key = data.draw(st.sampled_from(["Kp", "integral", "feedforward", "position", "x"]))
        doc["controllers"][1][ctrl] = {key: data.draw(hostile)}
        keys.append(key)
    try:
        parse_study_file(doc, source="f.toml")
    except StudyFileError as exc:
        msg = str(exc)
        assert msg.startswith("f.toml: ") and "\n" not in msg and len(msg) < 600, msg
        assert any(k in msg for k in keys) or "[parameters" in msg or "claims" in msg, (keys, msg)


@settings(max_examples=40, deadline=2000, derandomize=True)
@given(st.text(alphabet=st.sampled_from(list("[]{}.=,\"'#\n abc1")), max_size=200))
def test_study_file_text_fuzz_never_escapes(tmp_path_factory, text):
    from studies.experiment import load_study_file

    path = tmp_path_factory.mktemp("fz") / "f.toml"
    path.write_text(text)
    with pytest.raises(StudyFileError) as err:
        load_study_file(path)
    assert "\n" not in str(err.value)


_json_leaf = st.one_of(st.none(), st.booleans(), st.integers(min_value=-10**20, max_value=10**20),
                       st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=5),
                       st.builds(np.float64, st.floats(allow_nan=False)), st.sampled_from([-0.0, 5e-324, 1e308]))
_json_value = st.recursive(_json_leaf, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.tuples(inner, inner),
    st.dictionaries(st.one_of(st.text(max_size=3), st.integers(0, 3)), inner, max_size=3)), max_leaves=12)


@FAST
@given(log=st.dictionaries(st.text(max_size=4), _json_value, max_size=4))
def test_a_journal_log_handed_to_its_reader_is_what_json_gives_back(log):
    """studies.tuning.storage._as_read (a process's own appends kept for its reader without the
    JSON round trip where that is a plain copy): what ``json.loads`` of the line gives (the same
    repr: types, key types, NaN and -0.0 as well as values),
    nested containers, tuples, non-string keys, numpy scalars and NaN included; and a copy."""
    import json

    from studies.tuning.storage import _as_read, _line

    log = {"op_code": 8, **log}
    got, line = _as_read(log)
    want = json.loads(_line(log))
    assert repr(got) == repr(want)
    assert line is None or line == _line(log)
    for k, v in log.items():
        if isinstance(v, (dict, list, tuple)):
            assert got[k] is not v
