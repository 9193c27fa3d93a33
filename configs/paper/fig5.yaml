# Paper Figure 5: accuracy, retained cases and approximation failures against the
# retrieval radius (§5 second paragraph).  Otherwise as Figure 4: 50 model
# instances per radius, 50 rollouts each; radius i's instance k is trained on the
# same rollouts as every other radius's instance k (a paired comparison).
experiment:
  kind: radius_sweep
  radii: [0.001, 0.0025, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.025, 0.03]
  n_instances: 50
  n_train: 50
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
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/fig5
