# CASML against the models a researcher would pick instead, on the Nao arm under
# joint control (issue 11, part 5): actions are increments of the five arm joints
# (rad, each within +-0.03), the state the five measured joint angles (rad) and the
# hand position (m), 8-D, so a model has to learn the arm's kinematics.
#
#   casml run configs/compare/nao_joint.yaml     (see docs/comparison.md for the time)
#
# The policy is configs/planning/nao_joint_random.yaml's: random joint increments,
# uniform inside the bounds and correlated over ~10 steps, 100 steps from the arm's
# rest pose. Every model of an instance learns from the same simulator trajectories
# and is scored on the same 10 held-out ones; budget b trains on the first b of the
# instance's 50. The joint angles dominate the state distances, so CASML's radius is
# in those mixed units (configs/planning/nao_joint_random.yaml); its kNN variant
# standardises each dimension instead. The paper's four metrics mix rad and m
# (docs/backends.md, "Joint control"); the energy score is in the same mixed units.
experiment:
  kind: compare
  budgets: [5, 10, 25, 50]
  n_instances: 5
  n_test: 10
  level: 0.9
  max_attempts: 10
  models:
    # configs/planning/nao_joint_random.yaml's CASML: radius 0.02, rho 0.9
    - name: casml
      retrieval: {name: radius, radius: 0.02}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 2}
    # the 10 nearest cases in standardised units: a query always retrieves
    - name: casml
      retrieval: {name: knn, k: 10, state_scale: standardize}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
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
  labels: [casml, casml_knn, knn_gaussian, gp, mlp_ensemble, casml_plus]
backend:
  name: mujoco
  control: joint
policies:
  policy: {kind: uniform, n_steps: 100, seed: 0, smoothness: 0.9}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/compare/nao_joint
