# @package _global_
# The thesis's proposed future work: thesis/aux with ADP replaced by the path-progress task
# (regress the remaining geodesic distance from the belief) at ADP's loss factor.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: bert
  - override /aux: [cpca, pbl, gid, progress]

aux_fusion: attention
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
