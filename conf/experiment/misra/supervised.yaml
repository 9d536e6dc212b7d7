# @package _global_
# Misra et al. 2017, SUPERVISED: log-likelihood of the demonstrations, Adam 1e-3, 32 steps per update.
# CPU budget (one core, ~110 training frames/s): 8 epochs of 2,000 episodes (each epoch a fresh
# shuffle of the corpus: 16k demonstrations, ~230k frames, 1.35 passes; the paper trained for days),
# selection on the first 150 dev episodes after each.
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
  epochs: 8
  episodes_per_epoch: 2000
  select_episodes: 150
  stop_weight: 13.0
  collect_episodes: 48
