# @package _global_
# Misra et al. 2017, supervised with an oracle planner: predict the block and its target position
# from the start image and the instruction; the lattice A* moves it there. CPU budget: 4 epochs of
# 3,000 start frames (one per episode), selection on 300 dev episodes.
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: oracle_planner
  - override /trainer: oracle_planner

num_threads: 1
trainer:
  epochs: 4
  episodes_per_epoch: 3000
  select_episodes: 300
