# Benchmark: Gymnasium MuJoCo InvertedPendulum-v5 (docs/benchmarks.md). One
# planner (CEM 30 x 30 x 4 with iCEM's colored noise and elite carry-over, on
# the environment's reward -- 1 per step the pole stays within 0.2 rad -- shaped
# for planning by a declared quadratic state cost) through every model, beside
# CEM on the simulator (the MuJoCo oracle, a clone restored by set_state(qpos,
# qvel)) and random forces, 3 seeds: 10 random episodes (a few steps each), then
# 4 planned episodes of at most 1,000 steps.
#
#   casml run configs/benchmarks/inverted_pendulum.yaml
#
# Target: return 1,000 (the maximum) within 2,000 environment steps ("env steps
# to threshold"), mean over 3 seeds. PETS (mbrl-lib): 20,000 steps. Every
# return here is the environment's own (unshaped) reward.
experiment:
  kind: benchmark
  # Cost shaping, planning only (docs/benchmarks.md): the planners score the
  # reward less 0.5 x^2 + theta^2 + 0.1 xdot^2 + 0.02 thetadot^2 of the next
  # state, so the cart stays near the middle of its rail; the episode's return
  # (and every number in the tables) is the environment's own reward.
  task: {name: gym, state_cost: [0.5, 1.0, 0.1, 0.02]}
  explore_episodes: 10
  episodes: 4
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
        n_candidates: 30
        horizon: 30
        iterations: 4
        n_elites: 5
        init_std: 0.2
        min_std: 0.02
        keep_elites: 3      # iCEM's elite carry-over
        noise_beta: 2.0     # iCEM's colored noise: smooth force sequences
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
