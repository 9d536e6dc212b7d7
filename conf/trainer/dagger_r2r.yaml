# VLN-CE DAgger on R2R (r2r_baselines/cma_da.yaml, seq2seq_da.yaml): 10 rounds of 5,000 episodes,
# beta = 0.75^i, 4 epochs over the aggregate per round, batches of 5, inflection weight 3.2.
defaults:
  - dagger
  - _self_

iterations: 10
update_size: 5000
p: 0.75
start_iteration: 0
epochs: 4
batch_size: 5
lr: 2.5e-4
inflection_weight: 3.2
stop_weight: 1.0  # VLN-CE's: the STOP labels weigh as the others
detour: 0.0  # VLN-CE's rounds have no detours
