# @package _global_
# The CMA of every row of the thesis table that has one (experiment=thesis/*): frozen instruction
# features, the profile's sizes, and RxR-Habitat's CMA, so none of the default run's additions
# (README, Agents), whatever the profile: no environmental dropout, room head, bump sensor or
# progress monitor. A CMA option the default run turns on is turned off here, once.
defaults:
  - override /policy: cma

encoder:
  mode: frozen
policy:
  hidden_size: ${profile.cma.hidden_size}
  instruction_hidden_size: ${profile.cma.instruction_hidden_size}
  visual_size: ${profile.cma.visual_size}
  visual_dropout: 0.0
  room_head: false
  bump_sensor: false
  progress_monitor: false
