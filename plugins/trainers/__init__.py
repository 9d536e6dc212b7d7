"""Built-in trainers, one algorithm per file. Config dataclasses live here (torch-free)."""

from __future__ import annotations

from vln import hookimpl


@hookimpl
def register_trainers(register):
    # --- imitation learning (imitation, dagger) ---
    # --- reinforcement learning / blocks (supervised, bandit, reinforce, dqn) ---
    pass
