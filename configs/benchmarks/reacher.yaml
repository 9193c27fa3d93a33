# Benchmark: Gymnasium MuJoCo Reacher-v5 (docs/benchmarks.md). One planner
# (CEM 100 x 10 x 2 on the environment's own reward, -|tip - target| - |u|^2 per
# step) through every model, beside CEM on the simulator (the MuJoCo oracle, a
# clone restored by set_state(qpos, qvel)) and random torques, 3 seeds: 10 random
# episodes of 50 steps, then 10 planned ones (1,000 steps in all).
#
#   casml run configs/benchmarks/reacher.yaml
#
# Target: final return (the last 3 episodes) within 10 % of the oracle's, within
# 5,000 environment steps, mean over 3 seeds. PETS: 15,000 steps (both versions).
experiment:
  kind: benchmark
  task: {name: gym}
  explore_episodes: 10
  episodes: 10
  n_seeds: 3
  observe: episode
  kd_tree_from: 256
  record_plans: 0
  threshold: -8.0
  final_episodes: 3
  after_episode: 10
  planners:
    - planner:
        name: cem
        n_candidates: 100
        horizon: 10
        iterations: 2
        n_elites: 10
        successor: mean
        failure_penalty: 1.0
      dynamics: [model, oracle]
    - planner: {name: random}
  models:
    # casml_plus: issue 17's best CASML (/work/notes/casml_plus.md, docs/comparison.md)
    - name: casml
      retrieval: {name: knn, k: 12, state_scale: standardize}
      reuse: {name: local_regression}
      retention: {name: all}
      scoring: {name: uniform}
    # casml_local_linear: the learner the committed numbers measured (docs/benchmarks.md)
    - name: casml
      retrieval: {name: knn, k: 5, state_scale: standardize}
      reuse: {name: local_linear, n_neighbors: 30}
      retention: {name: casml, tau: 1.0e-9, sigma: 1.0e-9}
      scoring: {name: hmm, n_states: 2}
    - {name: knn_gaussian, k: 10, n_candidates: 4}
    # one GP kernel for every state dimension: one fit per refit (8-10 were too slow here)
    - {name: gp, max_train: 300, n_candidates: 4, shared_kernel: true}
    - {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
  labels: [casml_plus, casml_local_linear, knn_gaussian, gp, mlp_ensemble]
backend:
  name: gymnasium
  id: Reacher-v5
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/benchmarks/reacher
