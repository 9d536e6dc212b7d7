# @package _global_
# The CMA of every row of the thesis table that has one (experiment=thesis/*): frozen instruction
# features and the profile's sizes, without the default run's additions (its room head, bump
# sensor, progress monitor, environmental dropout; README, Agents), which the profiles turn off.
# A new CMA option that the default run turns on takes its line here and in both profiles.
defaults:
  - override /policy: cma

encoder:
  mode: frozen
policy:
  hidden_size: ${profile.cma.hidden_size}
  instruction_hidden_size: ${profile.cma.instruction_hidden_size}
  visual_size: ${profile.cma.visual_size}
  visual_dropout: ${profile.cma.visual_dropout}
  room_head: ${profile.cma.room_head}
  bump_sensor: ${profile.cma.bump_sensor}
  progress_monitor: ${profile.cma.progress_monitor}
