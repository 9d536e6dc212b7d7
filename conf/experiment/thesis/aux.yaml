# @package _global_
# Table 6.1 "aux tasks (CPC|A, PBL, GID, ADP)": the baseline plus the four self-supervised
# losses at the thesis's settings (appendix B: CPC|A 0.5/4/0.2, PBL 0.2/4/0.15, GID and ADP
# 0.2/4/0.2), each on its own belief, fused for the policy by attention.
defaults:
  - override /encoder: bert
  - override /policy: cma
  - override /trainer: imitation
  - override /aux: [cpca, pbl, gid, adp]

aux_fusion: attention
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
