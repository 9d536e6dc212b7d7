# @package _global_
# Reference row: STOP at the first step (no training). SR 0 wherever starts are beyond 3 m.
defaults:
  - override /policy: stop
  - override /aux: []

train: false
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
