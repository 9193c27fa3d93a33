# Scorers compared (issue 11, part 2) on the paper's Nao arm, as
# configs/compare/scorers_nao.yaml but with the 10 nearest cases retrieved
# (the casml_knn model of configs/compare/nao.yaml) instead of the 1 mm
# radius: every query then has several candidates, so the scorer has
# something to weigh.  Reuse rho 0.97, retention tau 5 mm, sigma 1 mm, policy
# 'lift', MuJoCo, 50 instances, budgets 5-50 trajectories.
#
#   casml run configs/compare/scorers_nao_knn.yaml     (4 min 8 s wall on 2 cores, 1,000 units)
#
# The table and what it says: docs/comparison.md, "Scorers compared".
experiment:
  kind: compare
  budgets: [5, 10, 25, 50]
  n_instances: 50
  n_test: 10
  level: 0.9
  max_attempts: 10
  models:
    # the paper's scorer: a Gaussian HMM over states, 2 hidden states (the default)
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 2}
    # the same HMM with 10 hidden states (the authors' code's default)
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 10}
    # the control: every candidate of a query equally probable
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: uniform}
    # a Gaussian kernel density over the query's own candidates' state changes
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: delta_kde, bandwidth_factor: 1.0}
    # a Gaussian HMM over (state, state change), 10 hidden states
    - name: casml
      retrieval: {name: knn, k: 10}
      reuse: {name: cosine, rho: 0.97}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm_joint, n_states: 10}
  labels: [hmm2, hmm10, uniform, delta_kde, hmm_joint10]
backend:
  name: mujoco
policies:
  policy: {kind: scripted, name: lift}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/compare/scorers_nao_knn
