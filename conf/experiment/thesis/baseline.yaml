# @package _global_
# Table 6.1 "RxR-Habitat baseline (CMA, BERT features)": CMA on frozen BERT token features,
# trained from scratch by the thesis's recipe, teacher forcing (the starter code's), sized by the
# profile.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: bert
  - override /aux: []

num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
