# The paper's approximation experiment (Figure 4), built into casml, on the
# example's 7-D two-link arm with the CASML model: a 2-column policy file
# (torques, N m), 7-D states in rad, rad/s and m.  Torques are not state
# displacements, so the 'action' metric is left out; minmax, delta and
# position are Euclidean over all seven state dimensions.
#
#   casml run docs/examples/casml-example-plugin/configs/arm7_approximation.yaml
experiment:
  kind: approximation
  n_instances: 10
  n_train: 30
  max_attempts: 10
backend:
  name: two_link_arm
  torque_noise: 0.05
policies:
  policy: {kind: file, path: arm7_torques.csv}
model:
  name: casml
  preset: paper                   # the paper's retention (tau, sigma) and HMM scorer
  retrieval: {name: knn, k: 10}   # a radius means little across rad, rad/s and m
  reuse: {name: cosine, rho: 0.95}
executor: {backend: loky, n_jobs: 2}
seed: 0
output: results/arm7_approximation
