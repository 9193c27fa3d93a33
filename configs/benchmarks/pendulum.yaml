# Benchmark: Gymnasium's Pendulum-v1 swing-up at PILCO's budget (docs/benchmarks.md).
# One planner (CEM 100 x 25 x 2, iCEM colored noise and elite carry-over)
# through every model, beside CEM on the true
# dynamics (the oracle) and random torques, 3 seeds: 1 random episode, then 5
# planned ones, each learned after it ends (1,200 transitions in all).
#
#   casml run configs/benchmarks/pendulum.yaml
#
# Target: mean return >= -200 over the episodes after the first 600
# transitions (episodes 3, 4, 5: "return after" in benchmark_table.md),
# mean over the 3 seeds. PILCO: at most 480 transitions (nrontsis/PILCO).
experiment:
  kind: benchmark
  task: {name: gym}
  explore_episodes: 1
  episodes: 5
  n_seeds: 3
  observe: episode
  kd_tree_from: 256
  record_plans: 0
  threshold: -200.0          # "steps to threshold": the first episode with return >= -200
  final_episodes: 3
  after_episode: 3           # episodes 3, 4, 5 start after 600 transitions
  planners:
    - planner:
        name: cem
        n_candidates: 100
        horizon: 25            # 1.25 s ahead (at 15 the swing-up is often out of sight)
        iterations: 2
        n_elites: 10
        keep_elites: 5         # iCEM's elite carry-over
        noise_beta: 2.0        # iCEM's colored noise: smooth torque sequences
        successor: mean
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
      reuse: {name: local_linear, n_neighbors: 12}
      retention: {name: casml, tau: 1.0e-9, sigma: 1.0e-9}
      scoring: {name: hmm, n_states: 2}
    - {name: knn_gaussian, k: 10, n_candidates: 4}
    - {name: gp, max_train: 300, n_candidates: 4}
    - {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
  labels: [casml_plus, casml_local_linear, knn_gaussian, gp, mlp_ensemble]
backend:
  name: gymnasium
  id: Pendulum-v1
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/benchmarks/pendulum
