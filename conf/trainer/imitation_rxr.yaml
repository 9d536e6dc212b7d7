# VLN-CE / RxR-Habitat teacher forcing on RxR (rxr_baselines/rxr_cma_en.yaml): 15 epochs, batches
# of 3 episodes, inflection weight 1.9 (RxR's guide paths turn more often than R2R's).
defaults:
  - imitation
  - _self_

epochs: 15
batch_size: 3
lr: 2.5e-4
num_episodes: 0
inflection_weight: 1.9
