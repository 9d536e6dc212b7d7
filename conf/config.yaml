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
  - profile: embedded      # the thesis experiments' sizes and data; inert for a plain run
  - experiment: null

seed: 0
device: cpu
# torch intra-op threads; null = torch's default (one per core). 1 by default: the CPU-sized
# models gain little from a second thread, and with another process on the second core two
# threads train at 0.55x the speed of one (benchmarks/README.md, "Training").
num_threads: 1
train: true                # false: evaluate `checkpoint` only (what `vln eval` sets)
checkpoint: null           # weights to start from (a checkpoint dir)
resume: false              # continue the latest checkpoint of this run dir
keep_checkpoints: 2
aux_fusion: attention      # attention: per-task beliefs fused by attention; shared: the policy's belief
aux_fusion_entropy_coef: 0.075  # entropy bonus on the fusion weights (Ye et al.'s ObjectNav value)
experiment_name: null
data_dir: ${oc.env:VLN_DATA_DIR,'~/.cache/vln/data'}
cache_dir: ${oc.env:VLN_CACHE_DIR,'~/.cache/vln/cache'}

eval:
  splits: null             # null = the benchmark's eval splits
  # 8 environments stepped in this process, the policy acting on their frames as one batch: the
  # default run's val_unseen at 2.0x the episodes/s of one environment, with the same metrics
  # (benchmarks/README.md, "Training"); async_envs: true puts each in its own process
  num_envs: 8
  async_envs: false
  # splits evaluated at once, each in a forked worker process (one bar for all): the default run's
  # val_seen and val_unseen on the machine's two cores, the same metrics (README, Agents); 1 = one
  # after the other in this process
  processes: 2
  deterministic: true
  # Not VLN-CE's: STOP once the odometry of the executed actions says the agent's last N steps
  # forward all ended within circling_radius m of where it stands (vln.circling): a lost agent
  # stops rather than circling to the step limit. null = 30 where the benchmark walks and turns
  # (env=rooms, env=vlnce), off elsewhere; 0 = off (VLN-CE's greedy decoding). Chosen on val_seen:
  # docs/agents.md, "Stopping when circling".
  stop_when_circling: null
  circling_radius: 1.0
  # Not VLN-CE's: added to the STOP logit before decoding, STOP's odds times e^stop_bias (a
  # lost agent stops sooner, paths shorten); 0 = off (vln.evaluation.stop_bias)
  stop_bias: 0.0
  max_episodes: null

# --- scale-out (vln.distributed, vln.preemption; owned by the scale-out developer) ---
distributed:               # used when started as several processes (torchrun, submitit tasks_per_node)
  backend: auto            # auto: nccl when device is cuda, else gloo
  timeout_min: 30          # how long a collective waits for the slowest rank
preemption:
  signals: [SIGTERM, SIGUSR1]  # checkpoint and stop cleanly (+ submitit's USR2 inside a submitit job)

hydra:
  job:
    config:
      override_dirname:
        exclude_keys: [seed, hydra.launcher.n_jobs]
  callbacks:
    sweep_summary:
      _target_: vln.sweep.SweepSummary
