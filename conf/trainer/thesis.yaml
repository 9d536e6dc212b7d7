# The thesis (Padova 2022, appendix B), on the RxR-Habitat starter code: teacher forcing with
# batches of 1 episode (what fit its 8 GB GPU), 15 epochs, Adam lr 2.5e-4, RxR's inflection 1.9.
defaults:
  - imitation
  - _self_

epochs: 15
batch_size: 1
lr: 2.5e-4
num_episodes: 0
inflection_weight: 1.9
