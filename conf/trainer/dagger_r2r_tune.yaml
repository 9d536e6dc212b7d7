# VLN-CE's DAgger fine-tuning of a teacher-forced model (r2r_baselines/cma_pm_da_aug_tune.yaml):
# start from its weights (checkpoint=...), 10 rounds of 5,000 episodes, p = 0.5, beta starting at
# p^1 because round 0 (pure teacher forcing) already happened, 4 epochs per round.
defaults:
  - dagger
  - _self_

iterations: 10
update_size: 5000
p: 0.5
start_iteration: 1
epochs: 4
batch_size: 5
lr: 2.5e-4
inflection_weight: 3.2
stop_weight: 1.0  # VLN-CE's: the STOP labels weigh as the others
detour: 0.0  # VLN-CE's rounds have no detours
