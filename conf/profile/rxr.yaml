# @package _global_
# profile=rxr: the thesis sweep as the thesis ran it, on RxR-Habitat (RxR_VLNCE_v0 episodes over
# Matterport3D scenes) with the RxR-Habitat starter code's sensors and the thesis's recipe
# (appendix B): teacher forcing, batches of 1 episode, 15 epochs, Adam lr 2.5e-4, inflection 1.9
# (the values of trainer=thesis), multilingual BERT and roberta-large, on a GPU.
#
#   VLN_RXR_ROOT/datasets/RxR_VLNCE_v0/{split}/{split}_guide.json.gz (+ _gt)   episodes
#   VLN_RXR_ROOT/scene_datasets/mp3d/{scene}/{scene}.glb                      scenes
#   VLN_RXR_ROOT/ddppo-models/gibson-2plus-resnet50.pth                       DD-PPO depth weights
# (VLN-CE's `data/` layout; VLN_RXR_ROOT defaults to ./data as in VLN-CE.) Transformers checkpoints
# come from the local Hugging Face cache or the directories VLN_BERT / VLN_ROBERTA name: nothing is
# downloaded. DD-PPO's .pth pickles its config; load it once on a trusted machine and save its
# state_dict, since checkpoints are read weights-only.
defaults:
  - override /env: vlnce
  - override /visual: depth

profile:
  name: rxr
  data_root: ${oc.env:VLN_RXR_ROOT,data}
  bert_model: ${oc.env:VLN_BERT,bert-base-multilingual-cased}
  roberta_model: ${oc.env:VLN_ROBERTA,roberta-large}
  starter_checkpoint: ${oc.env:VLN_STARTER_CHECKPOINT,'none given (set VLN_STARTER_CHECKPOINT or checkpoint=PATH)'}
  mlm:                     # the thesis fine-tunes roberta-large by masked LM on RxR's instructions
    steps: 5000
    lr: 5.0e-5
    batch_size: 16
  cma:                     # VLN-CE's CMA sizes
    hidden_size: 512
    instruction_hidden_size: 128
    visual_size: 128
  trainer:                 # appendix B (= trainer=thesis): every training episode, 15 epochs
    num_episodes: 0
    epochs: 15
    batch_size: 1
    lr: 2.5e-4
    inflection_weight: 1.9  # RxR's
  random_probs: [0.02, 0.68, 0.15, 0.15, 0.0, 0.0]  # VLN-CE's random agent; never LOOK_UP/DOWN
  num_threads: null
  eval_splits: [val_unseen, val_seen]

device: cuda
env:
  data_root: ${profile.data_root}
  dataset: rxr
  episodes_dir: datasets/RxR_VLNCE_v0
  scenes_dir: scene_datasets
  sensor_preset: rxr       # 480x640 RGB-D, HFOV 79, TURN 30 degrees, LOOK_UP / LOOK_DOWN
  roles: [guide]
  languages: [en-US, en-IN]  # roberta-large is an English model: the thesis's English episodes
  eval_splits: [val_unseen, val_seen]
visual:
  backbone: resnet50
  checkpoint: ${profile.data_root}/ddppo-models/gibson-2plus-resnet50.pth
