# @package _global_
# Misra et al. 2017, demonstrations: the A* expert replayed (the env's expert_action, via policy=oracle).
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: oracle
  - override /trainer: null

train: false
