# Benchmark: Gymnasium MuJoCo InvertedPendulum-v5 (docs/benchmarks.md). One
# planner (CEM 60 x 15 x 2 on the environment's own reward: 1 per step the pole
# stays within 0.2 rad) through every model, beside CEM on the simulator (the
# MuJoCo oracle, a clone restored by set_state(qpos, qvel)) and random forces,
# 3 seeds: 10 random episodes (a few steps each), then 2 planned episodes of at
# most 1,000 steps.
#
#   casml run configs/benchmarks/inverted_pendulum.yaml
#
# Target: return 1,000 (the maximum) within 2,000 environment steps ("env steps
# to threshold"), mean over 3 seeds. PETS (mbrl-lib): 20,000 steps.
experiment:
  kind: benchmark
  task: {name: gym}
  explore_episodes: 10
  episodes: 2
  n_seeds: 3
  observe: episode
  kd_tree_from: 256
  record_plans: 0
  threshold: 1000.0
  final_episodes: 1
  after_episode: 10
  planners:
    - planner:
        name: cem
        n_candidates: 60
        horizon: 15
        iterations: 2
        n_elites: 6
        successor: mean
        failure_penalty: 1.0   # per unpredicted step: the reward of surviving it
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
      reuse: {name: local_linear, n_neighbors: 20}
      retention: {name: casml, tau: 1.0e-9, sigma: 1.0e-9}
      scoring: {name: hmm, n_states: 2}
    - {name: knn_gaussian, k: 10, n_candidates: 4}
    - {name: gp, max_train: 300, n_candidates: 4}
    - {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
  labels: [casml_plus, casml_local_linear, knn_gaussian, gp, mlp_ensemble]
backend:
  name: gymnasium
  id: InvertedPendulum-v5
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/benchmarks/inverted_pendulum
