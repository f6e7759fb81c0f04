"""Small helpers shared by test modules (the studies' own reference and a plain settling time)."""

import math

import numpy as np

from controllers import Controller
from studies.experiment import Quintic

DT = 0.1


def quintic_reference(T: float = 20.0, dt: float = DT, x1: float = 1.2, t_move: float = 5.0) -> np.ndarray:
    """The scenarios' smooth rest-to-rest move ``x_d, x_d', x_d''`` (K+1, 3), quintic 0 -> x1 [m] in t_move [s]."""
    t = np.arange(int(round(T / dt)) + 1) * dt
    return Quintic(target=x1, duration=t_move).sample(t)


def settling_time(time, x, target: float, band: float = 0.02) -> float:
    """First time [s] after which ``|x - target| <= band |target|`` holds to the end (inf if never)."""
    outside = np.flatnonzero(np.abs(x - target) > band * abs(target))
    if len(outside) == 0:
        return float(time[0])
    if outside[-1] == len(x) - 1:
        return math.inf
    return float(time[outside[-1] + 1])


def seed_floor_cache(scenario: str = "none-v1", variant: str = "faithful") -> None:
    """Put the fixture floor of ``scenario`` (tests/golden/floors.json) into the floor cache, so a
    test that needs it does not solve it (~15 s cold); it is validated on read like any cached floor."""
    import json
    from pathlib import Path

    import numpy as np

    from ocp_crane import CraneParams
    from studies.experiment import get_scenario
    from studies.analysis import floors as F

    entry = next(e for e in json.loads((Path(__file__).resolve().parent / "golden" / "floors.json").read_text())
                 if e["scenario"] == scenario and e["variant"] == variant)
    sc = get_scenario(scenario)
    if variant != sc.plant.model:
        sc = sc.with_(plant=CraneParams(model=variant))
    key = F.floor_key(sc, entry["seed"])
    floor = F.Floor(scenario=sc.name, seed=entry["seed"], mse=entry["mse"], inputs=np.asarray(entry["inputs"]),
                    objective=entry["mse"], status="fixture", iterations=0, solve_time=0.0, cached=False, key=key)
    F._write_cached(F.floor_folder() / f"{sc.name}-{entry['seed']}-{key[:24]}.json", floor)


class Replay(Controller):
    """Plays back a fixed input sequence (open loop)."""

    name = "replay"

    def __init__(self, inputs, **kw):
        super().__init__(**kw)
        self._u = np.asarray(inputs, dtype=float)

    def _reset(self, rngs):
        pass

    def _step(self, t, y, r):
        return np.full(self.batch_size_, self._u[min(self.k_, self._u.size - 1)]), {}
