# @package _global_
# Misra et al. 2017, SUPERVISED: log-likelihood of the demonstrations, Adam 1e-3, 32 steps per update.
# CPU budget (one core, ~112 training frames/s): 2 epochs, each a whole pass over the training split
# (episodes_per_epoch 0: 11,871 demonstrations, 184k frames, 27 min) in a fresh shuffle, selection on
# the first 150 dev episodes after each. The released agent trains up to 1,000 epochs with early
# stopping and one update per demonstration from a 2,000-frame replay (~2.2 uses of each frame per
# epoch, here 1); README, Blocks world.
# stop_weight 13 (the paper: 1): a demonstration has 13.3 moves and one STOP; weighting STOP by the
# moves it follows balances STOP against moving, so the short-trained policy stops instead of
# repeating its last move to the horizon (README, Blocks world).
# Minibatches: 32 steps mixed across 48 collected demonstrations (trainer.step_minibatches, as
# Misra's replay sampling), not 2-3 whole episodes.
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: misra
  - override /trainer: supervised

num_threads: 1
trainer:
  epochs: 2
  episodes_per_epoch: 0
  select_episodes: 150
  stop_weight: 13.0
  collect_episodes: 48
