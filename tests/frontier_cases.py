"""The runs whose hindsight frontiers tests/golden/frontiers.json holds (written by
benchmarks/bench_frontier.py, validated by replay when read): the paper's step, a stand-in for
the sea-state regulation scenario (until the scenarios of issue 22 exist on main) and a
drag-free one-mode case where every frontier point is a convex QP."""

from ocp_crane import CraneParams, Sinusoid
from studies.experiment import Disturbance, Step, get_scenario

#: Shipped controllers run against the frontiers in the default suite (NMPC: in the benchmark).
FAST_CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")


def cases() -> dict:
    """``{name: Scenario}``: the runs of the fixture (each scenario's first seed)."""
    step = get_scenario("none-v1")
    # a 0.3 m move (the actuator never saturates) and a 100 N force near the 0.6 Hz pendulum
    # mode distributed along the load: rejecting it decides the MSE, not the saturated transient
    sea = step.with_(name="sea-stand-in-v1", reference=Step(target=0.3),
                     disturbance=Disturbance(name="resonant", sines=(Sinusoid(100.0, 0.6),), entry="distributed"),
                     description="stand-in: 0.3 m move, 100 N at 0.6 Hz distributed on the load")
    qp = step.with_(name="qp-v1", duration=6.0, plant=CraneParams(n_modes=1, C_d=0.0),
                    description="drag-free, one mode, 6 s: the frontier problem is a convex QP")
    return {"none-v1": step, "sea-stand-in-v1": sea, "qp-v1": qp}
