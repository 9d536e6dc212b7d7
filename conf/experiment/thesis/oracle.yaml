# @package _global_
# Reference row: the environment's expert (shortest-path follower) as the policy, the ceiling
# a learned agent can reach here (no training).
defaults:
  - override /policy: oracle
  - override /aux: []

train: false
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
