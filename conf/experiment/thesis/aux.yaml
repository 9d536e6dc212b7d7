# @package _global_
# Table 6.1 "aux tasks (CPC|A, PBL, GID, ADP)": the baseline plus the four self-supervised
# losses at the thesis's settings (appendix B: CPC|A 0.5/4/0.2, PBL 0.2/4/0.15, GID and ADP
# 0.2/4/0.2), each on its own belief, fused for the policy by attention.
defaults:
  - /thesis/cma
  - /thesis/recipe
  - override /encoder: bert
  - override /aux: [cpca, pbl, gid, adp]

aux_fusion: attention
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
encoder:
  model: ${profile.bert_model}
