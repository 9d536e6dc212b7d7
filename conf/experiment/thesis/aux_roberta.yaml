# @package _global_
# Table 6.1 "aux tasks + RoBERTa": thesis/aux with frozen RoBERTa features (not fine-tuned)
# in place of BERT's.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: roberta
  - override /aux: [cpca, pbl, gid, adp]

aux_fusion: attention
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.roberta_model}
