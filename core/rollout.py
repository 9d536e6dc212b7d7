"""Batched episodes over a gymnasium vector env: what every trainer learns from and evaluation scores.

One loop serves acting for DAgger, teacher forcing, the RL trainers and evaluation, so that an
episode is played the same way whichever of them asked for it. The policy's forward pass is batched
across the N sub-environments; each instruction is encoded once when its episode starts (frozen
BERT features are not recomputed every step). Episodes are recorded from the observation the agent
acted on: at step t the rollout holds obs_t, the expert action and geodesic distance of the info
that came with obs_t, the action taken and the reward that followed. The final observation after
the last action is not stored (no action was taken from it); the final info is ``Rollout.infos``.

Gymnasium 1.x vector envs reset a finished sub-environment in one of three ways
(``envs.metadata["autoreset_mode"]``); all three are handled:
  NEXT_STEP  the step after ``terminated``/``truncated`` ignores the action and returns the reset
             observation (the gymnasium default);
  SAME_STEP  the terminal step already returns the reset observation; the final info sits in
             ``infos["final_info"]``;
  DISABLED   we reset finished sub-environments ourselves with ``reset(options={"reset_mask": m})``.
A sub-environment that has played its quota keeps being stepped (vector envs step all of them at
once) and what it returns is dropped; the next ``collect`` starts with a fresh ``reset``.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

from vln.circling import CirclingStop
from vln.errors import UserError

DEALT_KEY = "episode_index"  # info key: the split index of an episode a deck dealt (run_episodes)
EXPERT_KEY = "expert_action"  # info key of the expert's action; obs key for policies with uses_expert
INSTRUCTION_KEY = "instruction"
MISSING_EXPERT = -1  # stored where an env gives no expert action (such steps carry no imitation loss)
# Per-step numeric info values kept in ``Rollout.extras`` (the aux ``progress`` task needs them).
STEP_INFO_KEYS = ("geodesic_distance",)


@dataclass
class Rollout:
    """A batch of B complete episodes, padded to T steps (time-major, as the policies' sequence mode).

    ``not_done`` is False only at t = 0 of each episode (padding is True so a recurrent pass over the
    batch is one segment); ``valid`` is False on padding. ``extras`` holds per-step values from the
    infos (``geodesic_distance`` (T, B) float, metres to the goal at obs_t) and ``own``, 1 where the
    executed action was the policy's own sample (not the expert's, nor a detour's, nor argmax):
    what a policy-gradient term may reinforce; ``logp``, the log-probability the acting policy gave
    that action (0 where it did not sample), from which the term measures how far training has
    moved the policy since.
    """

    obs: dict[str, torch.Tensor]
    instructions: list[str]
    actions: torch.Tensor
    expert_actions: torch.Tensor
    rewards: torch.Tensor
    not_done: torch.Tensor
    valid: torch.Tensor
    infos: list[dict[str, Any]]
    step_infos: list[list[dict[str, Any]]] | None = None
    extras: dict[str, torch.Tensor] = field(default_factory=dict)

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.actions.shape[1])

    @property
    def lengths(self) -> torch.Tensor:
        return self.valid.sum(0)

    def prev_actions(self) -> torch.Tensor:
        """The action executed at t-1 (0 at t = 0, where policies see ``not_done`` False anyway)."""
        prev = torch.zeros_like(self.actions)
        prev[1:] = self.actions[:-1]
        return prev

    def to(self, device: torch.device | str) -> Rollout:
        return replace(
            self,
            obs={k: v.to(device) for k, v in self.obs.items()},
            actions=self.actions.to(device),
            expert_actions=self.expert_actions.to(device),
            rewards=self.rewards.to(device),
            not_done=self.not_done.to(device),
            valid=self.valid.to(device),
            extras={k: v.to(device) for k, v in self.extras.items()},
        )

    def split(self) -> list[Rollout]:
        """One single-episode rollout per column, trimmed to its length (what a dataset stores)."""
        out = []
        for b in range(self.num_episodes):
            n = int(self.valid[:, b].sum())
            out.append(Rollout(
                obs={k: v[:n, b:b + 1].clone() for k, v in self.obs.items()},
                instructions=[self.instructions[b]],
                actions=self.actions[:n, b:b + 1].clone(),
                expert_actions=self.expert_actions[:n, b:b + 1].clone(),
                rewards=self.rewards[:n, b:b + 1].clone(),
                not_done=self.not_done[:n, b:b + 1].clone(),
                valid=self.valid[:n, b:b + 1].clone(),
                infos=[self.infos[b]],
                step_infos=[self.step_infos[b][:n]] if self.step_infos is not None else None,
                extras={k: v[:n, b:b + 1].clone() for k, v in self.extras.items()},
            ))
        return out

    @classmethod
    def cat(cls, rollouts: Sequence[Rollout]) -> Rollout:
        """Episodes side by side, padded to the longest: batches are drawn from a dataset with this."""
        if not rollouts:
            raise ValueError("Rollout.cat needs at least one rollout")
        T = max(r.num_steps for r in rollouts)

        def pad(tensors: list[torch.Tensor], fill: float | bool | int = 0) -> torch.Tensor:
            padded = []
            for t in tensors:
                if t.shape[0] < T:
                    filler = torch.full((T - t.shape[0], *t.shape[1:]), fill, dtype=t.dtype, device=t.device)
                    t = torch.cat([t, filler])
                padded.append(t)
            return torch.cat(padded, dim=1)

        keys = rollouts[0].obs.keys()
        extra_keys = set.intersection(*(set(r.extras) for r in rollouts))
        has_steps = all(r.step_infos is not None for r in rollouts)
        return cls(
            obs={k: pad([r.obs[k] for r in rollouts]) for k in keys},
            instructions=[s for r in rollouts for s in r.instructions],
            actions=pad([r.actions for r in rollouts]),
            expert_actions=pad([r.expert_actions for r in rollouts], MISSING_EXPERT),
            rewards=pad([r.rewards for r in rollouts]),
            not_done=pad([r.not_done for r in rollouts], True),
            valid=pad([r.valid for r in rollouts], False),
            infos=[i for r in rollouts for i in r.infos],
            step_infos=[s for r in rollouts for s in r.step_infos] if has_steps else None,
            extras={k: pad([r.extras[k] for r in rollouts], float("nan")) for k in sorted(extra_keys)},
        )


# --------------------------------------------------------------------------------------------------
# Episode datasets on disk: DAgger aggregates them over iterations and a resumed run reloads them.


def save_episodes(path: str | Path, episodes: Sequence[Rollout]) -> Path:
    """Single-episode rollouts as one safetensors file (steps concatenated, lengths in the header).

    The texts and final infos go in the safetensors metadata as JSON, so the file is self-contained
    and loading it never unpickles anything. Written to a temporary file then renamed: a killed run
    never leaves half a file, and no second in-memory copy of the data is made.
    """
    import os
    import tempfile

    from safetensors.torch import save_file

    if not episodes:
        raise ValueError("save_episodes needs at least one episode")
    flat = [ep for r in episodes for ep in (r.split() if r.num_episodes > 1 else [r])]
    tensors: dict[str, torch.Tensor] = {
        "lengths": torch.tensor([ep.num_steps for ep in flat], dtype=torch.long),
        "actions": torch.cat([ep.actions[:, 0] for ep in flat]),
        "expert_actions": torch.cat([ep.expert_actions[:, 0] for ep in flat]),
        "rewards": torch.cat([ep.rewards[:, 0] for ep in flat]),
    }
    for k in flat[0].obs:
        tensors[f"obs/{k}"] = torch.cat([ep.obs[k][:, 0] for ep in flat]).contiguous()
    for k in flat[0].extras:
        tensors[f"extras/{k}"] = torch.cat([ep.extras[k][:, 0] for ep in flat]).contiguous()
    meta = {"instructions": json.dumps([ep.instructions[0] for ep in flat]),
            "infos": json.dumps([ep.infos[0] for ep in flat], default=_jsonable)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=meta)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


class EpisodeFile(Sequence[Rollout]):
    """The episodes of a ``save_episodes`` file, read from disk when indexed (memory-mapped).

    DAgger's aggregate grows every round; reading each batch's episodes from the page cache keeps
    the training process's memory at the size of a batch, not of the dataset (VLN-CE's LMDB).
    """

    def __init__(self, path: str | Path) -> None:
        from safetensors import SafetensorError, safe_open

        self.path = Path(path)
        try:
            handle = safe_open(str(self.path), framework="pt")
            meta = handle.metadata() or {}
            self._instructions = json.loads(meta["instructions"])
            self._infos = json.loads(meta["infos"])
            lengths = handle.get_tensor("lengths").tolist()
            self._slices = {k: handle.get_slice(k) for k in handle.keys() if k != "lengths"}
        except (SafetensorError, OSError, KeyError, ValueError) as exc:
            raise UserError(f"episode file {self.path} is truncated or corrupt: {exc}") from None
        self._handle = handle
        self.lengths: list[int] = lengths
        self._offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(int).tolist()

    @property
    def infos(self) -> list[dict[str, Any]]:
        """Final infos without reading any observation."""
        return self._infos

    def __len__(self) -> int:
        return len(self._offsets) - 1

    def __getitem__(self, index: int) -> Rollout:  # type: ignore[override]
        if not -len(self) <= index < len(self):
            raise IndexError(index)
        index %= len(self)
        s, e = self._offsets[index], self._offsets[index + 1]
        part = {k: v[s:e].unsqueeze(1) for k, v in self._slices.items()}
        not_done = torch.ones(e - s, 1, dtype=torch.bool)
        not_done[0] = False
        return Rollout(
            obs={k[4:]: v for k, v in part.items() if k.startswith("obs/")},
            instructions=[self._instructions[index]],
            actions=part["actions"],
            expert_actions=part["expert_actions"],
            rewards=part["rewards"],
            not_done=not_done,
            valid=torch.ones(e - s, 1, dtype=torch.bool),
            infos=[self._infos[index]],
            extras={k[7:]: v for k, v in part.items() if k.startswith("extras/")},
        )


def load_episodes(path: str | Path) -> list[Rollout]:
    """Every episode of a ``save_episodes`` file, in memory."""
    return list(EpisodeFile(path))


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


# --------------------------------------------------------------------------------------------------
# Vector envs


class Pausable(gymnasium.Wrapper):
    """A sub-environment that, once ``paused``, answers step and reset with its last observation.

    A vector env steps every sub-environment each step, and one that has played its share of a
    round or an evaluation would go on walking, rendering and resetting into episodes nobody
    records while the others finish theirs: a fifth to a third of the default run's evaluation
    steps (benchmarks/README.md, "Training"). Paused, it costs nothing; the policy still gets its
    last frame in the batch, and the episodes of the others do not change.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        self.paused = False
        self._last: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        if self.paused:
            return self._last, {}
        obs, info = self.env.reset(**kwargs)
        self._last = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.paused:
            return self._last, 0.0, False, False, {}
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._last = obs
        return obs, reward, terminated, truncated, info


def _make_one(benchmark: Any, split: str, rank: int, world: int, seed: int, shuffle: bool) -> Any:
    return Pausable(benchmark.make_env(split, rank=rank, world=world, seed=seed, shuffle=shuffle))


def make_vector_env(benchmark: Any, split: str, num_envs: int = 1, *, seed: int = 0, shuffle: bool = False,
                    asynchronous: bool | None = None,
                    autoreset_mode: AutoresetMode = AutoresetMode.NEXT_STEP) -> gymnasium.vector.VectorEnv:
    """N sub-environments over disjoint shards ``rank::N`` of ``split``; one process each when N > 1.

    Sharding (not N copies of the split) is what lets evaluation play every episode exactly once;
    ``autoreset_mode=DISABLED`` where the caller resets by hand (``run_episodes``' deck).
    Async workers send observations through their pipes, not shared memory: gymnasium 1.4's
    shared-memory path returns a Dict space's ``Text`` entry (the instruction) as padding only.
    """
    if num_envs < 1:
        raise UserError(f"num_envs must be >= 1, got {num_envs}")
    fns = [functools.partial(_make_one, benchmark, split, i, num_envs, seed + i, shuffle)
           for i in range(num_envs)]
    if asynchronous is None:
        asynchronous = num_envs > 1
    if asynchronous:
        return gymnasium.vector.AsyncVectorEnv(fns, autoreset_mode=autoreset_mode, shared_memory=False)
    return gymnasium.vector.SyncVectorEnv(fns, autoreset_mode=autoreset_mode)


def _autoreset_mode(envs: gymnasium.vector.VectorEnv) -> AutoresetMode:
    mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    return AutoresetMode(mode) if isinstance(mode, str) else mode


def _info_at(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-environment i's info out of gymnasium's batched ``{key: array, _key: mask}`` form."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get(f"_{key}")
        if mask is not None and not mask[i]:
            continue
        if isinstance(value, dict):
            out[key] = _info_at(value, i)
        else:
            out[key] = _python(value[i])
    return out


def _infos(raw_infos: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """Per-sub-env infos without gymnasium's own ``final_obs``/``final_info`` (SAME_STEP) entries."""
    return [{k: v for k, v in _info_at(raw_infos, i).items() if k not in ("final_obs", "final_info")}
            for i in range(n)]


def _python(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _split_obs(obs: dict[str, Any]) -> tuple[dict[str, np.ndarray], list[str]]:
    """Array observation keys (to tensors) and the instruction texts (a gymnasium Text space)."""
    arrays: dict[str, np.ndarray] = {}
    texts: dict[str, list[str]] = {}
    for key, value in obs.items():
        if isinstance(value, (tuple, list)) or (isinstance(value, np.ndarray) and value.dtype.kind in "UO"):
            texts[key] = [str(v) for v in value]
        else:
            arrays[key] = np.asarray(value)
    if INSTRUCTION_KEY in texts:
        instructions = texts[INSTRUCTION_KEY]
    elif len(texts) == 1:
        instructions = next(iter(texts.values()))
    else:
        raise UserError(f"the environment's observations need one text key '{INSTRUCTION_KEY}' "
                        f"(got text keys {sorted(texts)})")
    return arrays, instructions


def _policy_device(policy: Any) -> torch.device:
    for p in policy.parameters():
        return p.device
    return torch.device("cpu")


class _Episode:
    """Steps of one episode being played by one sub-environment."""

    def __init__(self, instruction: str, info: dict[str, Any], keep_obs: bool, keep_step_infos: bool) -> None:
        self.instruction = instruction
        self.start_info = {k: info[k] for k in ("episode_id", "instruction_id", DEALT_KEY) if k in info}
        self.keep_obs, self.keep_step_infos = keep_obs, keep_step_infos
        self.obs: dict[str, list[np.ndarray]] = {}
        self.actions: list[int] = []
        self.experts: list[int] = []
        self.rewards: list[float] = []
        self.own: list[bool] = []
        self.logp: list[float] = []
        self.step_values: dict[str, list[float]] = {k: [] for k in STEP_INFO_KEYS}
        self.step_infos: list[dict[str, Any]] = []
        self.info = info  # the info that came with the observation about to be acted on
        self.final_info: dict[str, Any] = {}

    @property
    def expert(self) -> int:
        value = self.info.get(EXPERT_KEY)
        return MISSING_EXPERT if value is None else int(value)

    def record(self, obs: dict[str, np.ndarray], i: int, action: int, reward: float, own: bool,
               logp: float) -> None:
        if self.keep_obs:
            for k, v in obs.items():
                self.obs.setdefault(k, []).append(np.array(v[i], copy=True))
        self.actions.append(action)
        self.experts.append(self.expert)
        self.rewards.append(reward)
        self.own.append(own)
        self.logp.append(logp if own else 0.0)
        for k in STEP_INFO_KEYS:
            value = self.info.get(k)
            self.step_values[k].append(float("nan") if value is None else float(value))
        if self.keep_step_infos:
            self.step_infos.append(self.info)

    def finish(self, final_info: dict[str, Any]) -> None:
        self.final_info = {**self.start_info, **final_info}

    def to_rollout(self) -> Rollout:
        n = len(self.actions)
        not_done = torch.ones(n, 1, dtype=torch.bool)
        not_done[0] = False
        extras = {}
        for k, values in self.step_values.items():
            if not all(np.isnan(values)):
                extras[k] = torch.tensor(values, dtype=torch.float32)[:, None]
        extras["own"] = torch.tensor(self.own, dtype=torch.float32)[:, None]
        extras["logp"] = torch.tensor(self.logp, dtype=torch.float32)[:, None]
        return Rollout(
            obs={k: torch.from_numpy(np.stack(v))[:, None] for k, v in self.obs.items()},
            instructions=[self.instruction],
            actions=torch.tensor(self.actions, dtype=torch.long)[:, None],
            expert_actions=torch.tensor(self.experts, dtype=torch.long)[:, None],
            rewards=torch.tensor(self.rewards, dtype=torch.float32)[:, None],
            not_done=not_done,
            valid=torch.ones(n, 1, dtype=torch.bool),
            infos=[self.final_info],
            step_infos=[self.step_infos] if self.keep_step_infos else None,
            extras=extras,
        )


def _pad_rows(rows: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-env encoded instructions (L_i, D) + masks (L_i,) -> (N, L, D), (N, L) padded with False."""
    L = max(max(int(f.shape[0]) for f, _ in rows), 1)
    feats = rows[0][0]
    out = feats.new_zeros((len(rows), L, *feats.shape[1:]))
    mask = torch.zeros(len(rows), L, dtype=torch.bool, device=feats.device)
    for i, (f, m) in enumerate(rows):
        out[i, : f.shape[0]] = f
        mask[i, : m.shape[0]] = m
    return out, mask


def run_episodes(policy: Any, envs: gymnasium.vector.VectorEnv, quotas: Sequence[int], *, beta: float = 0.0,
                 deterministic: bool = False, generator: torch.Generator | None = None,
                 seed: int | None = None, keep_obs: bool = True, keep_step_infos: bool = False,
                 encode_obs: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]] | None = None,
                 detour: float = 0.0, detours: Sequence[Sequence[int]] = (),
                 circling: CirclingStop | None = None, deck: Iterator[int] | None = None,
                 logit_bias: torch.Tensor | None = None) -> Iterator[tuple[int, int, Rollout]]:
    """Play ``quotas[i]`` episodes on sub-environment i; yield ``(i, k, episode)`` as each k-th ends.

    ``deck`` (sub-environments that reset by hand, ``AutoresetMode.DISABLED``, and play
    ``reset(options={"episode_index": j})``): after its quota a sub-environment plays the next
    episode index the deck deals, until it is empty; the index is the episode's info
    ``episode_index``. Evaluation deals its split so that no sub-environment waits for another
    that drew the long episodes: greedy, each episode plays as on its fixed shard.

    ``beta`` is the probability of executing the expert's action instead of the policy's (teacher
    forcing at 1, DAgger's mixture in between); at 1 the policy is not run at all. Policies with
    ``uses_expert = True`` (the oracle) get the expert action as observation key ``expert_action``.

    ``encode_obs`` turns a step's batched observations into what the policy acts on and what the
    episode records in their place: a frozen visual encoder's features, computed once per frame
    rather than once to act and again to store. Where the policy does not run (beta = 1) the raw
    observations are recorded, and a caller encodes whole episodes in larger batches.

    ``detour`` is the probability per step that a sub-environment starts one of ``detours`` (action
    sequences, one drawn at random), executed whatever the policy or the expert chose; never at an
    episode's first step. It is noise in the collected data (DART, Laskey et al. 2017) of a kind
    the expert's own paths never show: a turn and a few steps forward off the route meet a door
    jamb or a wall, and the stored episodes hold those blocked steps labelled with the expert's way
    back. Episodes record what was executed.

    ``circling`` (evaluation's ``eval.stop_when_circling``) makes the policy's action STOP once
    the odometry of the executed actions says it is circling (``vln.circling``). ``logit_bias``
    (num_actions,) is added to the policy's logits before decoding (``eval.stop_bias``).
    """
    N = envs.num_envs
    if len(quotas) != N:
        raise ValueError(f"{len(quotas)} quotas for {N} environments")
    mode = _autoreset_mode(envs)
    uses_expert = bool(getattr(policy, "uses_expert", False))
    teacher = beta >= 1.0  # every executed action is the expert's: nothing for the policy to do
    device = _policy_device(policy)
    remaining = list(quotas)
    played = [0] * N
    paused = [False] * N  # sub-envs done with their quota (``Pausable``; ignored by other envs)
    current: list[_Episode | None] = [None] * N
    rows: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * N

    envs.set_attr("paused", paused)  # envs reused from a previous call play again

    def pause(i: int) -> None:
        paused[i] = True
        envs.set_attr("paused", paused)

    raw_obs, raw_infos = envs.reset(seed=seed)
    obs, texts = _split_obs(raw_obs)
    infos = _infos(raw_infos, N)

    def start(envs_idx: list[int]) -> None:
        """Open episodes on these sub-environments and encode their instructions in one batch."""
        if not envs_idx:
            return
        for i in envs_idx:
            current[i] = _Episode(texts[i], infos[i], keep_obs, keep_step_infos)
        if teacher:
            return
        with torch.no_grad():
            feats, mask = policy.encode_instruction([texts[i] for i in envs_idx])
        for j, i in enumerate(envs_idx):
            rows[i] = (feats[j], mask[j])

    start([i for i in range(N) if remaining[i] > 0])
    state = policy.initial_state(N)
    if isinstance(state, torch.Tensor):
        state = state.to(device)
    prev_action = torch.zeros(N, dtype=torch.long, device=device)
    not_done = torch.zeros(N, dtype=torch.bool, device=device)
    pending = np.zeros(N, dtype=bool)  # NEXT_STEP: this sub-env resets (ignoring its action) next step
    scripts: list[list[int]] = [[] for _ in range(N)]  # what is left of each sub-env's detour
    odometry = circling.initial_state(N, device) if circling is not None else None

    while any(current[i] is not None or (pending[i] and remaining[i] > 0) for i in range(N)):
        recorded = obs
        experts = torch.tensor([ep.expert if ep is not None else MISSING_EXPERT for ep in current],
                               dtype=torch.long, device=device)
        acting = torch.tensor([ep is not None for ep in current], device=device)
        if teacher:
            actions = experts.clamp(min=0)  # sub-envs with no episode: any action, dropped
            use_expert = acting
            own = [False] * N
            logp = [0.0] * N
        else:
            # Sub-environments with no episode reuse some instruction: their outputs are discarded.
            filler = next(r for r in rows if r is not None)
            instruction = _pad_rows([r if r is not None else filler for r in rows])
            obs_t = {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in obs.items()}
            if encode_obs is not None:
                with torch.no_grad():
                    obs_t = encode_obs(obs_t)
                recorded = {k: v.cpu().numpy() for k, v in obs_t.items()}
            if uses_expert:
                obs_t[EXPERT_KEY] = experts
            with torch.no_grad():
                out = policy.step(obs_t, instruction, state, prev_action, not_done)
            state, logits = out.state, out.logits
            if logit_bias is not None:
                logits = logits + logit_bias.to(logits)
            if circling is not None:
                odometry, circles = circling.update(odometry, prev_action, obs_t.get("blocked"), not_done)
                logits = circling.apply(logits, circles)
            if deterministic:
                actions = logits.argmax(-1)
            else:
                probs = torch.softmax(logits.float(), -1)
                actions = torch.multinomial(probs, 1, generator=generator).squeeze(-1)
            use_expert = torch.zeros(N, dtype=torch.bool, device=device)
            if beta > 0.0:
                use_expert = torch.rand(N, generator=generator).to(device) < beta
                actions = torch.where(use_expert & (experts >= 0), experts, actions)
            own = [False] * N if deterministic else (~(use_expert & (experts >= 0))).tolist()
            logp = torch.log_softmax(logits.float(), -1).gather(-1, actions[:, None]).squeeze(-1).tolist()
        if detour > 0.0:
            starts = (torch.rand(N, generator=generator) < detour).tolist()
            picks = torch.randint(len(detours), (N,), generator=generator).tolist()
            actions = actions.clone()
            for i in range(N):
                if current[i] is None or not bool(not_done[i]):
                    scripts[i] = []
                    continue
                if not scripts[i] and starts[i]:
                    scripts[i] = list(detours[picks[i]])
                if scripts[i]:
                    actions[i] = scripts[i].pop(0)
                    own[i] = False
        if bool((use_expert & acting & (experts == MISSING_EXPERT)).any()):
            raise UserError("beta > 0 needs the environment's info['expert_action'] at every step")
        actions_np = actions.cpu().numpy()

        raw_obs, rewards, terminated, truncated, raw_infos = envs.step(actions_np)
        new_obs, texts = _split_obs(raw_obs)
        infos = _infos(raw_infos, N)
        done = np.logical_or(terminated, truncated)
        starting: list[int] = []
        continuing = np.zeros(N, dtype=bool)
        for i in range(N):
            ep = current[i]
            if mode == AutoresetMode.NEXT_STEP and pending[i]:
                if remaining[i] > 0:
                    starting.append(i)  # this step was the reset: obs/info begin a new episode
                continue
            if ep is None:
                continue
            ep.record(recorded, i, int(actions_np[i]), float(rewards[i]), bool(own[i]), float(logp[i]))
            if not done[i]:
                ep.info = infos[i]
                continuing[i] = True
                continue
            if mode == AutoresetMode.SAME_STEP:
                final = _info_at(raw_infos["final_info"], i) if "final_info" in raw_infos else {}
            else:
                final = infos[i]
            ep.finish(final)
            current[i] = None  # rows[i] stays: an idle sub-env still needs some instruction input
            remaining[i] -= 1
            played[i] += 1
            if remaining[i] == 0 and deck is None:
                pause(i)
            yield i, played[i] - 1, ep.to_rollout()
            if mode == AutoresetMode.SAME_STEP and remaining[i] > 0:
                starting.append(i)
        if mode == AutoresetMode.DISABLED:
            # finished and idle sub-envs alike must be reset by hand
            dealt: dict[int, int] = {}
            if deck is not None:
                for i in np.flatnonzero(done & (np.asarray(remaining) == 0)):
                    index = next(deck, None)
                    if index is None:
                        pause(i)
                    else:
                        dealt[int(i)] = index
                        remaining[i] += 1
            plain = done.copy()
            plain[list(dealt)] = False
            resets = [(plain, {})] if plain.any() else []  # one reset for the undealt, one per dealt
            resets += [(np.arange(N) == i, {DEALT_KEY: j}) for i, j in dealt.items()]
            for mask, options in resets:
                reset_obs, reset_infos = envs.reset(options={"reset_mask": mask, **options})
                new_obs, texts = _split_obs(reset_obs)
                reset_list = _infos(reset_infos, N)
                for i in np.flatnonzero(mask):
                    infos[i] = {**reset_list[i], **options}
                    if remaining[i] > 0:
                        starting.append(int(i))
        obs = new_obs
        start(starting)
        pending = done.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(N, dtype=bool)
        not_done = torch.from_numpy(continuing).to(device)
        prev_action = actions


def returns_to_go(rewards: torch.Tensor, valid: torch.Tensor, gamma: float = 1.0) -> torch.Tensor:
    """(T, B) Σ_{t' >= t} γ^(t'-t) r_t' within each episode (padding contributes 0 and gets 0): what
    a policy gradient reinforces each action by."""
    rewards = rewards * valid
    out = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = rewards[t] + gamma * running
        out[t] = running
    return out * valid


def spread(num_episodes: int, num_envs: int) -> list[int]:
    """Episodes per sub-environment when ``num_episodes`` are shared as evenly as possible."""
    return [num_episodes // num_envs + (1 if i < num_episodes % num_envs else 0) for i in range(num_envs)]


def collect(policy: Any, envs: gymnasium.vector.VectorEnv, num_episodes: int, *, beta: float = 0.0,
            deterministic: bool = False, generator: torch.Generator | None = None, seed: int | None = None,
            keep_step_infos: bool = False, on_episode: Callable[[Rollout], None] | None = None) -> Rollout:
    """``num_episodes`` complete episodes, spread evenly over the sub-environments, as one Rollout.

    Columns are ordered by (sub-environment, episode index), which depends on nothing but the envs
    and the generator, so a run repeats exactly. ``seed`` seeds the initial reset (fresh envs);
    ``on_episode`` is called as each episode ends (progress bars).
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    quotas = spread(num_episodes, envs.num_envs)
    was_training = policy.training
    policy.eval()
    found: dict[tuple[int, int], Rollout] = {}
    try:
        for i, k, episode in run_episodes(policy, envs, quotas, beta=beta, deterministic=deterministic,
                                          generator=generator, seed=seed, keep_step_infos=keep_step_infos):
            found[(i, k)] = episode
            if on_episode is not None:
                on_episode(episode)
    finally:
        policy.train(was_training)
    return Rollout.cat([found[key] for key in sorted(found)])
