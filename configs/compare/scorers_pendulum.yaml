# Scorers compared (issue 11, part 2) on Gymnasium's Pendulum-v1 (states
# cos θ, sin θ, θ̇ in rad/s; action the torque, N m, ±2): the CASML model of
# configs/compare/pendulum.yaml (standardised 10-nearest retrieval, rho 0.9,
# tau 0.1, sigma 0.1) five times, differing only in how the candidates of a
# query are weighed.
#
#   casml run configs/compare/scorers_pendulum.yaml   (1 min 59 s wall on 2 cores, 200 units)
#
# One open-loop torque sequence (100 steps, uniform in ±2 N m, correlated over
# ~10 steps), episodes from Pendulum-v1's random start angles; every model of an
# instance learns from the same episodes and is scored on the same 10 held-out
# ones (1,000 transitions).  Torques are not state displacements: no 'action'
# metric.  The table and what it says: docs/comparison.md, "Scorers compared".
experiment:
  kind: compare
  budgets: [5, 10, 25, 50]
  n_instances: 10
  n_test: 10
  level: 0.9
  max_attempts: 10
  models:
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: hmm, n_states: 2}
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: hmm, n_states: 10}
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: uniform}
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: delta_kde, bandwidth_factor: 1.0}
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.1, sigma: 0.1}
      scoring: {name: hmm_joint, n_states: 10}
  labels: [hmm2, hmm10, uniform, delta_kde, hmm_joint10]
backend:
  name: gymnasium
  id: Pendulum-v1
  max_episode_steps: 100
policies:
  policy: {kind: uniform, n_steps: 100, seed: 0, smoothness: 0.9}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/compare/scorers_pendulum
