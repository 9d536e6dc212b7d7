# @package _global_
# Misra et al. 2017, RANDOM: a uniform action among the 81 every step, until STOP or the horizon.
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: random
  - override /trainer: null

train: false
