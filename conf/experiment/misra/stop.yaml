# @package _global_
# Misra et al. 2017, STOP: stop at once (distance error of the start; dev 5.93 / 5.69 on these files).
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: stop
  - override /trainer: null

train: false
