"""Built-in trainers, one algorithm per file. Config dataclasses live here (torch-free)."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from vln import hookimpl

# --- imitation learning: configs (imitation, dagger) ---
# Defaults are CPU-sized so the default `vln run` trains in minutes; the VLN-CE and thesis recipes
# are YAML presets in conf/trainer/ (`trainer=dagger_r2r`, `trainer=thesis`, ...).


@dataclass
class ImitationConfig:
    epochs: int = 15
    batch_size: int = 5  # episodes per update (VLN-CE 5; the thesis 1)
    lr: float = 2.5e-4  # Adam
    # constant (VLN-CE's) or cosine: the rate falls from lr to 0 over the run's updates
    lr_schedule: str = "constant"
    num_episodes: int = 0  # expert episodes to collect; 0 = every training episode once
    inflection_weight: float = 3.2  # R2R 3.2, RxR 1.9; 1.0 turns inflection weighting off
    # Not VLN-CE's: the loss weight of the expert's STOP labels, times inflection's (1 = VLN-CE's)
    stop_weight: float = 1.0
    grad_clip: float = 0.0  # max gradient norm; 0 = no clipping
    num_envs: int = 1  # environments stepped together for collection; the policy acts on them as a batch
    # True: each environment in its own process (gymnasium AsyncVectorEnv); False: all in the
    # trainer's, faster on 2 cores with a frozen pretrained encoder (benchmarks/README.md, "Collection")
    async_envs: bool = True
    keep_data: bool = False  # keep the collected episodes (<run_dir>/trainer_data) after training
    # probability per step of a detour while collecting: a turn and detour_steps MOVE_FORWARDs
    # whatever the expert says (blocked steps and recoveries in the data; vln.rollout.run_episodes)
    detour: float = 0.0
    detour_steps: int = 6
    # updates of the policy's room head alone (policy.room_head) on 64 frames of the first
    # collected episodes each, before the first epoch; 0: none
    room_head_pretrain: int = 1000


@dataclass
class DaggerConfig:
    iterations: int = 2  # aggregation rounds (VLN-CE 10; 2 keep `vln run` near 15 CPU minutes)
    update_size: int = 400  # episodes collected per round (VLN-CE 5000)
    # beta = p ** iteration, the probability of executing the expert's action. With the goal's
    # object (policy.goal_object=true) 0.25 gives the best agent measured (val_unseen SR 0.565,
    # nDTW 0.449 over seeds 0-3) but its longer second round takes the run to 17.2 min here
    # (docs/agents.md, "The goal's object")
    p: float = 0.5
    start_iteration: int = 0  # 1 when fine-tuning a teacher-forced model (VLN-CE's *_tune recipes)
    epochs: int = 3  # passes over the aggregated data per round (VLN-CE 4)
    batch_size: int = 5
    # Adam. VLN-CE's 2.5e-4 (trainer=dagger_r2r) suits its frozen pretrained visual encoders; the
    # default run's from-scratch CNN at 1e-3 starts to use the instruction within the budget
    # (val_unseen SR 0.25 vs 0.21, blanked 0.14: docs/agents.md).
    lr: float = 1e-3
    lr_schedule: str = "constant"  # as imitation's
    inflection_weight: float = 3.2
    # as imitation's; VLN-CE's is 1 (trainer=dagger_r2r). 3: over seeds 0-8 val_unseen SR 0.551 and
    # nDTW 0.500 against 1's 0.510 and 0.464, val_seen's both up too, in the same time (docs/agents.md,
    # "The STOP label weighted" and "The STOP weight over nine seeds")
    stop_weight: float = 3.0
    grad_clip: float = 0.0
    # eight environments in the trainer's process: the policy acts on their frames as one batch, so
    # the β = 0.5 round takes half the time (benchmarks/README.md, "Collection")
    num_envs: int = 8
    async_envs: bool = False
    keep_data: bool = False
    # as imitation's: a detour at 1 step in 20, a turn and 6 steps forward, puts 179 blocked steps
    # into 80 expert episodes, against 5 without (docs/agents.md, "A new host, a faster default,
    # and detours")
    detour: float = 0.05
    detour_steps: int = 6
    # as imitation's, on the first round's episodes; its loss levels off by ~500 updates
    room_head_pretrain: int = 500
    # Not VLN-CE's: the weight of a policy-gradient term on the steps where the policy's own sampled
    # action was executed (mixed imitation and RL, as RCM, Wang et al. 2019): PPO's clipped ratio,
    # the env's reward to the episode's end less a critic's value of the belief. 0: imitation only.
    # With env.reward=ndtw and 0.5 it raised SR at seed 0 but not nDTW (docs/agents.md, "A critic")
    rl_weight: float = 0.0
    rl_gamma: float = 1.0  # the discount of the rewards to the episode's end


def _il_trainer(module: str) -> Callable[..., Any]:
    def factory(cfg: Any, **context: Any) -> Any:
        return importlib.import_module(f"vln.plugins.trainers.{module}").factory(cfg, **context)

    factory.__name__ = f"{module}_factory"
    return factory


# --- reinforcement learning / blocks: configs (supervised, bandit, reinforce, dqn, oracle_planner) ---
# Misra et al. 2017's hyper-parameters; epochs and episodes_per_epoch are CPU-sized (an epoch of the
# blocks corpus is 11,871 episodes, ~170k frames; the paper trained ~2.5M frames on a GPU).


@dataclass
class SupervisedConfig:
    epochs: int = 2
    episodes_per_epoch: int = 0  # 0 = the whole training split
    lr: float = 1e-3  # Adam
    batch_size: int = 32  # steps per update (whole episodes, so a few episodes per minibatch)
    collect_episodes: int = 16  # demonstrations played per round, shuffled into minibatches
    grad_clip: float = 5.0  # per gradient tensor (Misra's clip_by_norm); 0 = none
    stop_weight: float = 1.0  # loss weight of the demonstrations' STOP steps; 1 = the paper's
    # Markov policies: minibatches of steps mixed across the collect_episodes episodes (Misra's
    # replay sampling) instead of whole episodes; recurrent policies and aux tasks keep episodes
    step_minibatches: bool = True
    select_split: str = ""  # "" = the benchmark's first eval split (dev)
    select_episodes: int = 0  # episodes scored for model selection; 0 = the whole split
    num_envs: int = 1


@dataclass
class BanditConfig:
    epochs: int = 2  # RL epochs after the supervised start
    episodes_per_epoch: int = 0
    lr: float = 2.5e-4
    entropy: float = 0.1  # lambda
    grad_clip: float = 5.0
    batch_size: int = 32  # steps per update
    collect_episodes: int = 16  # episodes acted per round before their updates
    init_epochs: int = 2  # supervised epochs first (0: start from the run's checkpoint=)
    init_episodes: int = 0  # episodes per supervised epoch; 0 = episodes_per_epoch
    init_lr: float = 1e-3
    stop_weight: float = 1.0  # of the supervised start's STOP steps (supervised.imitation_loss)
    step_minibatches: bool = True  # of the supervised start (SupervisedConfig)
    reset_direction_head: bool = True  # re-draw it after the supervised start, as the paper
    select_split: str = ""
    select_episodes: int = 0
    num_envs: int = 1


@dataclass
class ReinforceConfig(BanditConfig):
    pass


@dataclass
class DQNConfig:
    epochs: int = 2
    episodes_per_epoch: int = 0
    lr: float = 2.5e-4
    gamma: float = 1.0
    replay_size: int = 2000  # transitions
    batch_size: int = 32  # transitions per update
    updates_per_episode: float = 1.0
    rho: float = 0.5  # prioritised sweeping: fraction of each minibatch with reward >= min_reward
    min_reward: float = 0.0
    epsilon_start: float = 1.0
    epsilon_end: float = 0.1
    epsilon_steps: int = 100_000  # environment steps of the linear decay
    grad_clip: float = 5.0
    collect_episodes: int = 4
    select_split: str = ""
    select_episodes: int = 0
    num_envs: int = 1


@dataclass
class OraclePlannerTrainerConfig:
    epochs: int = 2
    episodes_per_epoch: int = 0
    lr: float = 1e-3
    batch_size: int = 32  # episodes (one start observation each) per update
    target_weight: float = 1.0  # weight of the target-position loss (block lengths squared)
    grad_clip: float = 0.0
    select_split: str = ""
    select_episodes: int = 0
    num_envs: int = 1


def _rl_trainer(module: str) -> Callable[..., Any]:
    def factory(cfg: Any, **context: Any) -> Any:
        return importlib.import_module(f"vln.plugins.trainers.{module}").factory(cfg, **context)

    factory.__name__ = f"{module}_factory"
    return factory


@hookimpl
def register_trainers(register):
    # --- imitation learning (imitation, dagger) ---
    register("imitation", _il_trainer("imitation"), ImitationConfig)
    register("dagger", _il_trainer("dagger"), DaggerConfig)
    # --- reinforcement learning / blocks (supervised, bandit, reinforce, dqn) ---
    register("supervised", _rl_trainer("supervised"), SupervisedConfig)
    register("bandit", _rl_trainer("bandit"), BanditConfig)
    register("reinforce", _rl_trainer("reinforce"), ReinforceConfig)
    register("dqn", _rl_trainer("dqn"), DQNConfig)
    register("oracle_planner", _rl_trainer("oracle_planner"), OraclePlannerTrainerConfig)
