# @package _global_
# Table 6.1 "starter-code checkpoint, no training": the baseline's model (CMA, BERT features)
# with weights from a checkpoint trained elsewhere, evaluated with no further training. The
# checkpoint is checkpoint=PATH or, in a sweep over every row, $VLN_STARTER_CHECKPOINT: a checkpoint
# dir such as RUN_DIR/checkpoints/final of an earlier `vln run experiment=thesis/baseline`.
defaults:
  - override /encoder: bert
  - override /policy: cma
  - override /aux: []

train: false
checkpoint: ${profile.starter_checkpoint}
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
  mode: frozen
policy:
  hidden_size: ${profile.cma.hidden_size}
  instruction_hidden_size: ${profile.cma.instruction_hidden_size}
  visual_size: ${profile.cma.visual_size}
  visual_dropout: ${profile.cma.visual_dropout}
  room_head: ${profile.cma.room_head}
  bump_sensor: ${profile.cma.bump_sensor}
  progress_monitor: ${profile.cma.progress_monitor}
