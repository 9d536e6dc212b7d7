# @package _global_
# Misra et al. 2017, REINFORCE: total shaped return, no baseline; same start and entropy as the bandit.
# On CPU start from a SUPERVISED run as for the bandit (checkpoint=..., trainer.init_epochs=0).
# CPU budget: 2 epochs of 250 episodes.
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: misra
  - override /trainer: reinforce

num_threads: 1
env:
  reward_shaping: full
trainer:
  epochs: 2
  episodes_per_epoch: 250
  init_epochs: 2
  init_episodes: 400
  select_episodes: 150
