# @package _global_
# The thesis's first follow-up: thesis/aux without ADP, whose loss it saw stay at its floor.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: bert
  - override /aux: [cpca, pbl, gid]

aux_fusion: attention
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
