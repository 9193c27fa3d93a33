# CASML against the models a researcher would pick instead, on the paper's Nao
# arm (Cartesian control, MuJoCo) and the Figure-4 policy 'lift' (74 steps).
#
#   casml run configs/compare/nao.yaml          (about 4 minutes on 2 cores)
#
# Every model of an instance learns from the same simulator trajectories and is
# scored on the same 10 held-out ones; budget b trains on the first b of the
# instance's 50.  Per model and budget: the energy score and 90 % coverage of
# the one-step successor distributions at the 740 held-out transitions, the
# fraction of them predicted, the paper's four metrics of an approximation of
# the policy against the held-out trajectories, fit and query time, model size.
# The table and what it says: docs/comparison.md.
experiment:
  kind: compare
  budgets: [5, 10, 25, 50]
  n_instances: 10
  n_test: 10
  level: 0.9
  max_attempts: 10
  models:
    # the paper's Figure-4 model: 1 mm radius retrieval, rho 0.97, tau 5 mm, sigma 1 mm
    - name: casml
      retrieval: {name: radius, radius: 0.001}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 2}
    # the same with the 10 nearest cases: a query always retrieves
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 2}
    # k-nearest-neighbour Gaussian (Ormoneit & Sen; Jong & Stone)
    - {name: knn_gaussian, k: 10, n_candidates: 32}
    # PILCO's model class: one GP per state dimension, a 300-experience subset
    - {name: gp, max_train: 300, n_candidates: 32}
    # PETS's model class: 5 bootstrapped networks, one candidate each
    - {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
    # casml_plus (issue 17): the best CASML found -- the 12 nearest cases in standardised
    # states, each adapted by its nearby cases' local regressions (fitted once, at fit time)
    # and made a Gaussian kernel whose width comes from the residuals with each case's
    # episode left out; every
    # experience kept; equal weights (docs/comparison.md, "casml_plus")
    - name: casml
      retrieval: {name: knn, k: 12, state_scale: standardize}
      reuse: {name: local_regression}
      retention: {name: all}
      scoring: {name: uniform}
  labels: [casml, casml_knn, knn_gaussian, gp, mlp_ensemble, casml_plus]
backend:
  name: mujoco
policies:
  policy: {kind: scripted, name: lift}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/compare/nao
