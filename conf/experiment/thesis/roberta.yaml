# @package _global_
# Table 6.1 "RoBERTa, no fine-tuning": the baseline with frozen RoBERTa token features in place
# of BERT's. The checkpoint is the profile's ($VLN_ROBERTA): none ships on PyPI, none is substituted.
defaults:
  - override /encoder: roberta
  - override /policy: cma
  - override /trainer: imitation
  - override /aux: []

num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.roberta_model}
  mode: frozen
policy:
  hidden_size: ${profile.cma.hidden_size}
  instruction_hidden_size: ${profile.cma.instruction_hidden_size}
  visual_size: ${profile.cma.visual_size}
  visual_dropout: ${profile.cma.visual_dropout}
  room_head: ${profile.cma.room_head}
  bump_sensor: ${profile.cma.bump_sensor}
  progress_monitor: ${profile.cma.progress_monitor}
trainer:
  num_episodes: ${profile.trainer.num_episodes}
  epochs: ${profile.trainer.epochs}
  batch_size: ${profile.trainer.batch_size}
  lr: ${profile.trainer.lr}
  inflection_weight: ${profile.trainer.inflection_weight}
