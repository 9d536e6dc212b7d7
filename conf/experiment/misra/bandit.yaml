# @package _global_
# Misra et al. 2017, the contextual bandit with shaped reward (F1 + F2), entropy 0.1, Adam 2.5e-4.
# The paper starts from 2 epochs of SUPERVISED with the direction head re-drawn (init_epochs); on
# CPU start from a SUPERVISED run instead: checkpoint=<run>/checkpoints/best trainer.init_epochs=0
# (the head is still re-drawn); a SUPERVISED run of the experiment's 2 whole passes is the paper's
# 2-epoch start. CPU budget: 24 epochs of 400 episodes (~90 min on one core; the fifth round's
# run, docs/blocks.md; the paper trains up to 1,000 epochs of 11,196), selection on 150 dev
# episodes after each (and once before the first, on the re-drawn head).
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: misra
  - override /trainer: bandit

num_threads: 1
env:
  reward_shaping: full
trainer:
  epochs: 24
  episodes_per_epoch: 400
  init_epochs: 2
  init_episodes: 2000
  stop_weight: 13.0
  collect_episodes: 16
  select_episodes: 150
