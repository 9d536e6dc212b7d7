# VLN-CE teacher forcing on R2R (vlnce_baselines/config/r2r_baselines/cma.yaml): the whole training
# split (10,819 episodes) collected once with the expert, 45 epochs, batches of 5 episodes,
# inflection weight 3.2. VLN-CE's Seq2Seq recipe (seq2seq.yaml) is the same with 15 epochs.
defaults:
  - imitation
  - _self_

epochs: 45
batch_size: 5
lr: 2.5e-4
num_episodes: 0
inflection_weight: 3.2
