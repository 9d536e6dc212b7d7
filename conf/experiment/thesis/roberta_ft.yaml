# @package _global_
# Table 6.1 "RoBERTa, MLM fine-tuned on the instructions": RoBERTa first fine-tuned by masked
# LM (dynamic masking) on the training split's instructions, then frozen features as in
# thesis/roberta. The fine-tune runs once and every seed reuses it (cached by content hash).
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
  mlm:
    steps: ${profile.mlm.steps}
    lr: ${profile.mlm.lr}
    batch_size: ${profile.mlm.batch_size}
