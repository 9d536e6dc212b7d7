# @package _global_
# Reference row: VLN-CE's random agent, actions drawn with the profile's probabilities until it
# draws STOP or the horizon ends the episode (no training). The draws follow the run seed, so the
# seeds of a sweep are independent samples.
defaults:
  - override /policy: random
  - override /aux: []

train: false
num_threads: ${profile.num_threads}
eval:
  splits: ${profile.eval_splits}
policy:
  probs: ${profile.random_probs}
  seed: ${seed}
