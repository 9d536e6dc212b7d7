# @package _global_
# Table 6.1 "RxR-Habitat baseline (CMA, BERT features)": CMA on frozen BERT token features,
# trained from scratch by the thesis's recipe, teacher forcing (the starter code's), sized by the
# profile.
defaults:
  - override /encoder: bert
  - override /policy: cma
  - override /trainer: imitation
  - override /aux: []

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
trainer:
  num_episodes: ${profile.trainer.num_episodes}
  epochs: ${profile.trainer.epochs}
  batch_size: ${profile.trainer.batch_size}
  lr: ${profile.trainer.lr}
  inflection_weight: ${profile.trainer.inflection_weight}
