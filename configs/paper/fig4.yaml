# Paper Figure 4: approximation error of one policy (§4, §5 first paragraph).
# 50 model instances, each trained on 50 simulator rollouts of the policy;
# radius-based retrieval with a 1 mm radius, rho = 0.97, tau = 5 mm, sigma = 1 mm.
# Run: casml run configs/paper/fig4.yaml   (PyBullet: --set backend.name=pybullet)
experiment:
  kind: approximation
  n_instances: 50
  n_train: 50
  max_attempts: 10
backend:
  name: mujoco
policies:
  # 74 steps, mean step 3.3 mm: the length and speed of the paper's recorded policy
  policy: {kind: scripted, name: lift}
model:
  retrieval: {name: radius, radius: 0.001}
  reuse: {name: cosine, rho: 0.97}
  retention: {name: casml, tau: 0.005, sigma: 0.001}
  scoring: {name: hmm, n_states: 2}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/fig4
