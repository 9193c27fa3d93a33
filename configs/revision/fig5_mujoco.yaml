# Case revision (issue 11, part 3) on Figure 5's radii, MuJoCo: configs/paper/fig5.yaml
# with 50 fresh reference rollouts per instance (so the held-out energy score is
# reported) and the competence-preserving deletion.  The run without revision is
# the same file with --set model.revision=null (docs/revision.md).
experiment:
  kind: radius_sweep
  radii: [0.001, 0.0025, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.025, 0.03]
  n_instances: 50
  n_train: 50
  n_reference: 50
  max_attempts: 10
backend:
  name: mujoco
policies:
  policy: {kind: scripted, name: lift}
model:
  retrieval: {name: radius, radius: 0.001}   # replaced by each radius of the sweep
  reuse: {name: cosine, rho: 0.97}
  retention: {name: casml, tau: 0.005, sigma: 0.001}
  scoring: {name: hmm, n_states: 2}
  revision: {name: competence, fraction: 0.33}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/revision/fig5_mujoco
