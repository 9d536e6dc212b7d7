# @package _global_
# Table 6.1 "RoBERTa, MLM fine-tuned on the instructions": RoBERTa first fine-tuned by masked
# LM (dynamic masking) on the training split's instructions, then frozen features as in
# thesis/roberta. The fine-tune runs once and every seed reuses it (cached by content hash).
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
  mlm:
    steps: ${profile.mlm.steps}
    lr: ${profile.mlm.lr}
    batch_size: ${profile.mlm.batch_size}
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
