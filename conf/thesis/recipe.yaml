# @package _global_
# The training of every trained row of the thesis table (experiment=thesis/*): teacher forcing
# (the RxR-Habitat starter code's) by the profile's recipe.
defaults:
  - override /trainer: imitation

trainer:
  num_episodes: ${profile.trainer.num_episodes}
  epochs: ${profile.trainer.epochs}
  batch_size: ${profile.trainer.batch_size}
  lr: ${profile.trainer.lr}
  inflection_weight: ${profile.trainer.inflection_weight}
