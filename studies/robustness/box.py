"""The worst-case search over a box of relative parameter errors, whatever it evaluates.

:func:`box_vertices` lays out the box's vertices (a full factorial, or a regular fraction of it
above eight parameters); :func:`search_box` searches the box in three stages (vertices, a Latin
hypercube, a coordinate search around the worst points). :func:`studies.robustness.matrix.worst_case`
evaluates each point by a closed-loop campaign.
"""

from __future__ import annotations

import numpy as np

__all__ = ["box_vertices", "search_box", "FULL_VERTICES"]

#: Up to this many box parameters every vertex is run (2^8 = 256); above, a fraction of 256.
FULL_VERTICES = 8


def box_vertices(k: int, box: float) -> list[tuple]:
    """The vertices of the box ``[-box, box]^k``: all ``2^k`` for ``k <= 8``; above, a regular
    ``2^(k-p)`` fraction in 256 runs (the first 8 coordinates a full factorial, each further one
    the product of the signs of as many of them as possible: 255, 254, ... in the Sylvester
    Hadamard order). Coordinate ``j`` of vertex ``i`` is ``-box`` where bit ``j`` of ``i`` is set,
    so vertex 0 is all ``+box``.

    Raises
    ------
    ValueError
        For ``k`` outside ``[1, 16]``.
    """
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 16:
        raise ValueError(f"k = {k!r} is not allowed: must be an integer number of box parameters in [1, 16]")
    if k <= FULL_VERTICES:
        columns = [1 << j for j in range(k)]
        runs = 1 << k
    else:
        runs = 1 << FULL_VERTICES
        extra = sorted((c for c in range(runs) if bin(c).count("1") >= 2),
                       key=lambda c: (-bin(c).count("1"), -c))[:k - FULL_VERTICES]
        columns = [1 << j for j in range(FULL_VERTICES)] + extra
    # Sylvester Hadamard entry (i, c) = (-1)^popcount(i & c)
    return [tuple(float(box) * (-1.0 if bin(i & c).count("1") % 2 else 1.0) for c in columns) for i in range(runs)]


def search_box(evaluate, k: int, box: float, *, vertices: bool = True, draws: int = 16, refine: int = 3,
               rounds: int = 2, seed: int = 0):
    """The point of ``[-box, box]^k`` with the largest score, searched in three stages.

    1. the vertices (:func:`box_vertices`), when ``vertices``;
    2. ``draws`` Latin-hypercube points (seeded by ``seed``);
    3. ``rounds`` times, every coordinate of each of the ``refine`` worst points so far moved
       by ``+-step`` (``box / 2``, halved each round, clipped to the box).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(points) -> scores``: a list of ``k``-tuples to a list of floats (larger is
        worse; ``inf`` for a diverged run), called once per stage (a batch).

    Returns
    -------
    point : tuple
        The worst point (the first evaluated among equals).
    evaluated : dict
        Every point evaluated -> ``(score, stage)`` with stage ``"vertex"``, ``"lhs"`` or
        ``"search"``, in evaluation order.
    """
    from ..experiment import latin_hypercube

    evaluated: dict = {}

    def run(points, stage):
        points = [p for p in dict.fromkeys(points) if p not in evaluated]
        if points:
            evaluated.update((p, (float(v), stage)) for p, v in zip(points, evaluate(points)))

    if vertices:
        run(box_vertices(k, box), "vertex")
    if draws > 0:
        lhs = latin_hypercube(draws, k, np.random.default_rng(seed))  # scipy's LatinHypercube(seed=seed)
        run([tuple(float(-box + 2 * box * u) for u in row) for row in lhs], "lhs")
    step = box / 2
    for _ in range(rounds):
        worst = sorted(evaluated, key=lambda p: evaluated[p][0], reverse=True)[:refine]
        candidates = []
        for p in worst:
            for j in range(k):
                for sgn in (-1.0, 1.0):
                    q = list(p)
                    q[j] = float(np.clip(q[j] + sgn * step, -box, box))
                    candidates.append(tuple(q))
        run(candidates, "search")
        step /= 2
    if not evaluated:
        raise ValueError("search_box: nothing to evaluate (no vertices and no draws)")
    return max(evaluated, key=lambda p: evaluated[p][0]), evaluated
