# CASML against the models a researcher would pick instead, on Gymnasium's
# Pendulum-v1 (states cos θ, sin θ, θ̇ in rad/s; action the torque, N m, ±2).
#
#   casml run configs/compare/pendulum.yaml     (see docs/comparison.md for the time)
#
# One open-loop torque sequence (100 steps, uniform in ±2 N m, correlated over
# ~10 steps), episodes from Pendulum-v1's random start angles; every model of an
# instance learns from the same episodes and is scored on the same 10 held-out
# ones (1,000 transitions).  Torques are not state displacements: no 'action'
# metric.  The CASML model is configs/gym/pendulum.yaml's (standardised k-NN
# retrieval: a radius in these mixed units would mean little).
experiment:
  kind: compare
  budgets: [5, 10, 25, 50]
  n_instances: 5
  n_test: 10
  level: 0.9
  max_attempts: 10
  models:
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: hmm, n_states: 2}
    - {name: knn_gaussian, k: 10, n_candidates: 32}
    - {name: gp, max_train: 300, n_candidates: 32}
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
  labels: [casml, knn_gaussian, gp, mlp_ensemble, casml_plus]
backend:
  name: gymnasium
  id: Pendulum-v1
  max_episode_steps: 100
policies:
  policy: {kind: uniform, n_steps: 100, seed: 0, smoothness: 0.9}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/compare/pendulum
