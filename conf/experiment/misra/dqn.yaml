# @package _global_
# Misra et al. 2017, DQN: 81 Q-values on the agent's hidden layer, replay 2,000 with prioritised
# sweeping, epsilon 1 -> 0.1 over 100k steps, target network synced each epoch, shaped reward.
# CPU budget: 2 epochs of 150 episodes (~12k acted frames, so epsilon only falls to ~0.9).
defaults:
  - override /env: blocks
  - override /encoder: null
  - override /visual: null
  - override /policy: misra
  - override /trainer: dqn

num_threads: 1
env:
  reward_shaping: full
policy:
  head: q
trainer:
  epochs: 2
  episodes_per_epoch: 150
  select_episodes: 100
