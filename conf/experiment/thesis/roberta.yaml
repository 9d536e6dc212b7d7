# @package _global_
# Table 6.1 "RoBERTa, no fine-tuning": the baseline with frozen RoBERTa token features in place
# of BERT's. The checkpoint is the profile's ($VLN_ROBERTA): none ships on PyPI, none is substituted.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: roberta
  - override /aux: []

num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.roberta_model}
