"""How much of a retention-built case base could competence-preserving deletion remove?

For ``--instances`` models of Figure 5's setting (50 simulator rollouts of
the ``lift`` policy each, the fig5 model at ``--radius``), with every
training experience as a problem (a case *solves* a problem when the
model's retrieval and reuse return it and its change is within the
tolerance of the problem's), prints per tolerance:

* the cases that are **pivotal** (the only solver of some problem): no
  competence-preserving deletion can remove them, so ``100 % - pivotal`` is
  an upper bound of what it can delete;
* the size of a greedy set cover of all problems by cases chosen among
  *all* experiences (Zhu & Yang 1999's competence-preserving addition, done
  offline with hindsight: a lower bound of what any re-selection of cases
  that keeps every problem solved would reach in practice).

Usage::

    python configs/revision/competence_analysis.py [--backend mujoco] [--radius 0.001]
        [--instances 4]

``docs/revision.md`` quotes its output.
"""

from __future__ import annotations

import argparse

import numpy as np

import casml
from casml.learner.case_base import CaseBase
from casml.policies.nao import scripted
from casml.sources.simulation import sample_trajectories


def solves(model: casml.CASML, cb: CaseBase, S, A, D, tolerance: float):
    """(problem, case) pairs where the case of ``cb`` solves the problem."""
    qi, ci = model.retrieval_.retrieve_batch(cb, S)
    keep = model.reuse_.similar(cb, ci, A[qi])
    qi, ci = qi[keep], ci[keep]
    ok = np.linalg.norm(cb.deltas[ci] - D[qi], axis=1) <= tolerance
    return qi[ok], ci[ok]


def greedy_cover(problem, case, n_cases: int, n_problems: int) -> int:
    """Size of a greedy set cover, in rounds of locally best, disjoint picks."""
    chosen = np.zeros(n_cases, dtype=bool)
    covered = np.zeros(n_problems, dtype=bool)
    while True:
        live = ~covered[problem]
        if not live.any():
            return int(chosen.sum())
        p, c = problem[live], case[live]
        gain = np.bincount(c, minlength=n_cases)
        key = gain[c].astype(float) * (n_cases + 1) + (n_cases - c)  # gain, then lower index
        best = np.full(n_problems, -1.0)
        np.maximum.at(best, p, key)
        beaten = np.bincount(c, weights=key != best[p], minlength=n_cases) > 0
        pick = (gain > 0) & ~beaten
        chosen |= pick
        covered[p[pick[c]]] = True


def main() -> None:
    """Print the table of pivotal cases and greedy cover sizes."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", default="mujoco")
    parser.add_argument("--radius", type=float, default=0.001)
    parser.add_argument("--instances", type=int, default=4)
    args = parser.parse_args()
    backend = casml.make_backend(args.backend)
    actions = scripted("lift")
    rows: dict[float, list[tuple[int, int, int, int]]] = {}
    for instance in range(args.instances):
        train = sample_trajectories(backend, actions, 50, 1000 + instance)
        model = casml.CASML.paper(retrieval={"name": "radius", "radius": args.radius}).fit(train)
        cb = model.case_base
        S = np.concatenate([t.states[:-1] for t in train])
        A = np.concatenate([t.actions for t in train])
        D = np.concatenate([np.diff(t.states, axis=0) for t in train])
        pool = CaseBase(S.shape[1], A.shape[1], capacity=len(S))
        for s, a, d in zip(S, A, D, strict=True):
            pool.append(s, a, d)
        for tolerance in (0.001, 0.002, np.inf):
            p, c = solves(model, cb, S, A, D, tolerance)
            reach = np.bincount(p, minlength=len(S))
            pivotal = np.zeros(len(cb), dtype=bool)
            pivotal[c[reach[p] == 1]] = True
            pp, pc = solves(model, pool, S, A, D, tolerance)
            cover = greedy_cover(pp, pc, len(S), len(S))
            rows.setdefault(tolerance, []).append((len(S), len(cb), int(pivotal.sum()), cover))
    backend.close()
    print(f"{args.backend}, radius {1e3 * args.radius:g} mm, {args.instances} instances (means)")
    print("| tolerance (mm) | experiences | cases | pivotal | not pivotal | greedy cover |")
    print("|---|---|---|---|---|---|")
    for tolerance, values in rows.items():
        n, cases, pivotal, cover = np.mean(values, axis=0)
        label = "any" if np.isinf(tolerance) else f"{1e3 * tolerance:g}"
        print(
            f"| {label} | {n:.0f} | {cases:.0f} | {pivotal:.0f} ({100 * pivotal / cases:.1f} %) "
            f"| {100 * (1 - pivotal / cases):.1f} % "
            f"| {cover:.0f} ({100 * (cover / cases - 1):+.0f} %) |"
        )


if __name__ == "__main__":
    main()
