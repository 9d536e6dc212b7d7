# The default run: CMA + DAgger on the embedded "rooms" benchmark, CPU-sized.
defaults:
  - _self_
  - env: rooms
  - encoder: lstm
  - visual: cnn
  - policy: cma
  - aux: []
  - trainer: dagger
  - logger: [local]
  - experiment: null

seed: 0
device: cpu
num_threads: null          # torch intra-op threads; null = torch's default
train: true                # false: evaluate `checkpoint` only (what `vln eval` sets)
checkpoint: null           # weights to start from (a checkpoint dir)
resume: false              # continue the latest checkpoint of this run dir
keep_checkpoints: 2
aux_fusion: attention      # attention: per-task beliefs fused by attention; shared: the policy's belief
experiment_name: null
data_dir: ${oc.env:VLN_DATA_DIR,'~/.cache/vln/data'}
cache_dir: ${oc.env:VLN_CACHE_DIR,'~/.cache/vln/cache'}

eval:
  splits: null             # null = the benchmark's eval splits
  num_envs: 1
  deterministic: true
  max_episodes: null

hydra:
  job:
    config:
      override_dirname:
        exclude_keys: [seed, hydra.launcher.n_jobs]
  callbacks:
    sweep_summary:
      _target_: vln.sweep.SweepSummary
