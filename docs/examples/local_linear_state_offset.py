"""One-step error of CASML's local_linear reuse on Pendulum-v1, with and without state_offset.

Random torques (uniform in +-2 N m, i.i.d.), 1,000-3,000 training transitions from episodes of
200 steps from random starts, 2,000 held-out transitions; the error is |probability-weighted mean
of the predicted theta_dot - the true one|.  Run: python docs/examples/local_linear_state_offset.py
(needs casml[gym]; about a minute).  docs/planning.md quotes its output.
"""

import numpy as np

import casml
from casml.backends import make_backend

backend = make_backend("gymnasium", id="Pendulum-v1")


def episodes(n_eps, seed):
    r = np.random.default_rng(seed)
    return [
        casml.rollout(backend, r.uniform(-2, 2, (200, 1)), seed=int(r.integers(2**31)))
        for _ in range(n_eps)
    ]


test = episodes(10, 99)
S = np.concatenate([t.states[:-1] for t in test])
A = np.concatenate([t.actions for t in test])
Y = np.concatenate([t.states[1:] for t in test])
for n_eps in (5, 10, 15):
    train = episodes(n_eps, n_eps)
    for offset in (False, True):
        model = casml.CASML.paper(
            retrieval={"name": "knn", "k": 5, "state_scale": [1.0, 1.0, 8.0]},
            reuse={"name": "local_linear", "n_neighbors": 12, "state_offset": offset},
            retention={"name": "casml", "tau": 1e-9, "sigma": 1e-9},
            random_state=0,
        ).fit(train)
        b = model.successors_batch(S, A)
        mean = np.stack([b[q].probs @ b[q].states for q in range(len(S))])
        err = np.abs(mean - Y)
        print(
            f"{n_eps * 200:5d} transitions  state_offset={offset!s:5}  theta_dot error "
            f"median {np.median(err[:, 2]):.4f} mean {err[:, 2].mean():.4f} rad/s  "
            f"cos/sin mean {err[:, :2].mean():.5f}"
        )
