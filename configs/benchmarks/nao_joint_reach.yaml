# Benchmark: the Nao arm (MuJoCo) under joint control reaching 20 targets 50-150 mm
# from the start hand (docs/benchmarks.md). One planner (CEM 100 x 8 x 3 on
# -distance per step) through every model, beside CEM on the simulator (the arm
# restored from snapshots) and random increments, 3 seeds: 15 babbling episodes of
# 100 steps (random joint increments, smoothness 0.9), then the 20 targets, each
# at most 100 steps (ends within 10 mm).
#
#   casml run configs/benchmarks/nao_joint_reach.yaml
#
# Target: >= 90 % of the targets within 10 mm ("success") after <= 2,000
# experiences (1,500 babbling plus the reaches'), mean over 3 seeds.
experiment:
  kind: benchmark
  task:
    name: reach
    tolerance: 0.01
    max_steps: 100
    target_spread: 0.6
    min_distance: 0.05
    max_distance: 0.15
  explore_episodes: 15
  explore_smoothness: 0.9
  episodes: 20
  n_seeds: 3
  observe: episode
  kd_tree_from: 256
  record_plans: 0
  threshold: -0.3            # m summed over an episode's steps
  final_episodes: 10
  after_episode: 15
  planners:
    - planner:
        name: cem
        n_candidates: 100
        horizon: 8
        iterations: 3
        n_elites: 10
        successor: mean
        failure_penalty: 1.0   # m per step a rollout could not predict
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
      reuse: {name: local_linear, n_neighbors: 30, neighborhood: state}
      retention: {name: casml, tau: 1.0e-9, sigma: 1.0e-9}
      scoring: {name: hmm, n_states: 2}
    # the paper's CASML (radius retrieval, cosine reuse, HMM scoring), at the radius
    # configs/planning/nao_joint_random.yaml uses for joint control
    - name: casml
      retrieval: {name: radius, radius: 0.02}
      reuse: {name: cosine, rho: 0.9}
      retention: {name: casml, tau: 0.005, sigma: 0.001}
      scoring: {name: hmm, n_states: 2}
    - {name: knn_gaussian, k: 10, n_candidates: 4}
    # one GP kernel for every state dimension: one fit per refit (8-10 were too slow here)
    - {name: gp, max_train: 300, n_candidates: 4, shared_kernel: true}
    - {name: mlp_ensemble, n_members: 5, hidden_layer_sizes: [64, 64]}
  labels: [casml_plus, casml_local_linear, casml_paper, knn_gaussian, gp, mlp_ensemble]
backend:
  name: mujoco
  control: joint
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/benchmarks/nao_joint_reach
