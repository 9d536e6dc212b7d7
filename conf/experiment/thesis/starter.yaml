# @package _global_
# Table 6.1 "starter-code checkpoint, no training": the baseline's model (CMA, BERT features)
# with weights from a checkpoint trained elsewhere, evaluated with no further training. The
# checkpoint is checkpoint=PATH or, in a sweep over every row, $VLN_STARTER_CHECKPOINT: a checkpoint
# dir such as RUN_DIR/checkpoints/final of an earlier `vln run experiment=thesis/baseline`.
defaults:
  - /thesis/cma
  - override /encoder: bert
  - override /aux: []

train: false
checkpoint: ${profile.starter_checkpoint}
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
