# @package _global_
# Misra et al. 2017, SUPERVISED: log-likelihood of the demonstrations, Adam 1e-3, 32 steps per update.
# CPU budget (a 2-core machine shared with six other jobs, ~10 training frames/s): 3 epochs of
# 400 episodes (~17k frames, a tenth of one pass over the corpus; the paper trained for days),
# selection on the first 150 dev episodes after each.
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: misra
  - override /trainer: supervised

num_threads: 1
trainer:
  epochs: 3
  episodes_per_epoch: 400
  select_episodes: 150
