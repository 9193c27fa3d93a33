# Beyond the paper: Figures 6-7 with action-offset adaptation in reuse.
# The same run as ../paper/fig6_7.yaml, except that a reused case predicts
# its state change adapted to the query action, Δs_c + (a - a_c), instead of
# Δs_c unchanged (see docs/learner.md and docs/results.md).
# A model is trained on one simulator trajectory of each of ten distinct policies,
# all from the same start pose, then approximates a policy it never saw; radius
# 15 mm and rho = 0.95.  Each of the 20 approximations is a model instance with
# its own training rollouts; all are scored against the same 20 simulator samples
# of the unseen policy.  The policies are variations of one motion, written by
# ../paper/policies/make_policies.py.  The paper reports a mean position error of 3.45 mm.
experiment:
  kind: generalization
  n_approximations: 20
  n_reference: 20
  max_attempts: 10
backend:
  name: mujoco
policies:
  policy: {kind: file, path: ../paper/policies/unseen.csv}
  train:
    - {kind: file, path: ../paper/policies/train_00.csv}
    - {kind: file, path: ../paper/policies/train_01.csv}
    - {kind: file, path: ../paper/policies/train_02.csv}
    - {kind: file, path: ../paper/policies/train_03.csv}
    - {kind: file, path: ../paper/policies/train_04.csv}
    - {kind: file, path: ../paper/policies/train_05.csv}
    - {kind: file, path: ../paper/policies/train_06.csv}
    - {kind: file, path: ../paper/policies/train_07.csv}
    - {kind: file, path: ../paper/policies/train_08.csv}
    - {kind: file, path: ../paper/policies/train_09.csv}
model:
  retrieval: {name: radius, radius: 0.015}
  reuse: {name: cosine, rho: 0.95, adaptation: action_offset}
  retention: {name: casml, tau: 0.005, sigma: 0.001}
  scoring: {name: hmm, n_states: 2}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/fig6_7_action_offset
