"""Search spaces declared next to the gains: checked data, defaults as one point."""

import math

import numpy as np
import pytest

from controllers import CONTROLLER_NAMES, controller_class
from controllers.hsmc import HsmcGains
from controllers.pid import PidGains
from controllers import Choice, Constraint, SearchSpace, SearchSpaceError, Tunable

TUNABLE = [n for n in CONTROLLER_NAMES if controller_class(n).search_space is not None]


def test_every_cheap_controller_declares_a_space():
    assert set(TUNABLE) >= {"pid", "lqr", "hsmc", "nnsmc", "proposed"}


@pytest.mark.parametrize("name", TUNABLE)
def test_defaults_are_a_point_of_the_space(name):
    cls = controller_class(name)
    space = cls.search_space
    assert space.gains_type is cls.gains_type
    point = space.default_point()
    for t in space.tunables:
        assert t.contains(point[t.name]), t.name
        if isinstance(t, Tunable):
            assert t.low <= point[t.name] <= t.high, t.name
    assert space.check(point) is point
    assert space.gains(point) == cls.gains_type()
    assert space.gains_dict(point) == {}


def test_pid_space_places_the_poles_and_reaches_other_ratios_and_modes():
    space = controller_class("pid").search_space
    point = space.default_point()
    # zeta = pole_ratio = 1: the triple pole of the bandwidth rule
    assert space.gains({**point, "omega": 2.0}) == PidGains.from_bandwidth(2.0)
    assert space.gains_dict({**point, "omega": 2.0}) == {"Kp": 1800.0, "Ki": 1200.0, "Kd": 900.0}
    # another point: the closed-loop polynomial M s^3 + Kd s^2 + Kp s + Ki has the asked roots
    g = space.gains({**point, "omega": 1.5, "zeta": 0.4, "pole_ratio": 3.0, "anti_windup": False,
                     "derivative": "error"})
    roots = np.sort_complex(np.roots([150.0, g.Kd, g.Kp, g.Ki]))
    pair = 1.5 * (-0.4 + 1j * np.sqrt(1 - 0.4 ** 2))
    assert np.allclose(roots, np.sort_complex([-4.5, pair, np.conj(pair)]), atol=1e-9)
    assert (g.anti_windup, g.derivative) == (False, "error")
    # the ratios leave the triple-pole line (Kp Kd / Ki = 9 M on it)
    assert abs(g.Kp * g.Kd / g.Ki / 150.0 - 9.0) > 1.0


def test_a_choice_is_checked_and_overridable():
    space = controller_class("pid").search_space
    point = space.default_point()
    with pytest.raises(SearchSpaceError, match=r"anti_windup = 1 is not allowed: must be one of \{True, False\}"):
        space.check({**point, "anti_windup": 1})
    with pytest.raises(SearchSpaceError, match="at least two distinct"):
        Choice("mode", ("a",))
    with pytest.raises(SearchSpaceError, match="Constraint between tunables"):
        SearchSpace(PidGains, space.tunables, builder="from_poles", default=point,
                    constraints=(Constraint("omega", "anti_windup"),))
    from studies.tuning.spec import tuning_space

    narrowed = tuning_space("pid", {"derivative": {"choices": ["error", "measurement"]}})
    assert narrowed.tunable("derivative").choices == ("error", "measurement")
    with pytest.raises(SearchSpaceError, match="must be among"):
        tuning_space("pid", {"derivative": {"choices": ["error", "setpoint"]}})
    with pytest.raises(SearchSpaceError, match="only 'choices' can be set"):
        tuning_space("pid", {"anti_windup": {"low": 0.0}})


@pytest.mark.parametrize("kwargs, match", [
    (dict(name="a", low=2.0, high=1.0), r"high = 1.0 is not allowed: must be > low = 2.0"),
    (dict(name="a", low=0.0, high=1.0, log=True), r"low = 0.0 is not allowed with log = True"),
    (dict(name="a", low=0.5, high=3.0, integer=True), r"integer parameter"),
    (dict(name="a", low=math.nan, high=1.0), r"low = nan is not allowed"),
    (dict(name="1a", low=0.0, high=1.0), r"name = '1a'"),
])
def test_bad_tunable_names_the_field(kwargs, match):
    with pytest.raises(SearchSpaceError, match=match):
        Tunable(**kwargs)


def test_bad_spaces_are_refused():
    with pytest.raises(SearchSpaceError, match="'c3' is not a gain"):
        SearchSpace(HsmcGains, (Tunable("c3", 0.1, 1.0),))
    with pytest.raises(SearchSpaceError, match="not a point of the space"):  # default c1 = 2 outside
        SearchSpace(HsmcGains, (Tunable("c1", 3.0, 4.0),))
    with pytest.raises(SearchSpaceError, match="must be unique"):
        SearchSpace(HsmcGains, (Tunable("c1", 1.0, 4.0), Tunable("c1", 1.0, 4.0)))
    with pytest.raises(SearchSpaceError, match="not a point of the space"):  # defaults: c2 = 0.5 < c1 = 2
        SearchSpace(HsmcGains, (Tunable("c1", 1.0, 4.0), Tunable("c2", 0.0, 1.0)),
                    constraints=(Constraint("c1", "c2"),))
    with pytest.raises(SearchSpaceError, match="must give the default point"):
        SearchSpace(PidGains, (Tunable("omega", 0.5, 2.0),), builder="from_bandwidth")
    with pytest.raises(SearchSpaceError, match="does not give PidGains"):
        SearchSpace(PidGains, (Tunable("omega", 0.5, 2.0),), builder="from_bandwidth", default={"omega": 1.5})


def test_check_names_the_parameter_out_of_place():
    space = controller_class("proposed").search_space
    point = space.default_point()
    with pytest.raises(SearchSpaceError, match=r"eta_min = .* must be <= eta_max"):
        space.check({**point, "eta_min": 2e-3, "eta_max": 1e-3})
    with pytest.raises(SearchSpaceError, match=r"Kp1 = 1.0 is not allowed: must be in \[40, 4000\]"):
        space.check({**point, "Kp1": 1.0})
    with pytest.raises(SearchSpaceError, match="'Kq' is not a tunable"):
        space.check({**point, "Kq": 1.0})


def test_the_docs_table_of_search_spaces_is_the_declared_one():
    from pathlib import Path

    from studies.tuning.report import search_spaces_markdown

    text = (Path(__file__).resolve().parents[1] / "docs" / "controllers.md").read_text()
    start = text.index("<!-- search-spaces:")
    body = text[text.index("\n", start) + 1:text.index("<!-- /search-spaces -->")]
    assert body == search_spaces_markdown()
