# A tiny run for tests and a quick look: 3 model instances, a short scripted policy.
experiment:
  kind: approximation
  n_instances: 3
  n_train: 10
  max_attempts: 5
backend:
  name: mujoco
policies:
  policy: {kind: scripted, name: reach_forward}
model:
  preset: paper   # the paper's Figure-4 model (its HMM scorer); the sections below as it has them
  retrieval: {name: radius, radius: 0.001}
  reuse: {name: cosine, rho: 0.97}
  retention: {name: casml, tau: 0.005, sigma: 0.001}
executor: {backend: loky, n_jobs: 2}
seed: 0
