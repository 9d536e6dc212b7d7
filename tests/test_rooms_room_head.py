"""Room labels on the training split and the CMA room head that learns from them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from rooms_helpers import tiny_config, tiny_dataset  # noqa: F401  (fixture)

from vln.errors import UserError
from vln.plugins.envs.rooms import make_benchmark
from vln.plugins.envs.rooms.house import ROOM_STYLE, ROOM_TYPES, House, load_sidecar
from vln.plugins.envs.rooms.sampling import goal_object
from vln.plugins.policies import CMAConfig
from vln.plugins.policies.cma import factory as cma_factory
from vln.plugins.policies.room_head import pretrain
from vln.rollout import collect, make_vector_env


def _bench(dataset, **overrides):
    return make_benchmark(OmegaConf.structured(tiny_config(**overrides)), data_dir=dataset.parent)


def _policy(bench, **overrides):
    from vln.plugins.encoders import CNNVisualConfig, LSTMEncoderConfig
    from vln.plugins.encoders.rnn import build_lstm
    from vln.plugins.encoders.visual import build_cnn

    torch.manual_seed(0)
    cfg = OmegaConf.structured(CMAConfig(hidden_size=32, instruction_hidden_size=16, visual_size=16,
                                         **overrides))
    words = build_lstm(OmegaConf.structured(LSTMEncoderConfig(hidden_size=16)), benchmark=bench)
    vision = build_cnn(OmegaConf.structured(CNNVisualConfig(channels=[8, 8, 8], rgb_size=16, depth_size=16)))
    return cma_factory(cfg, benchmark=bench, instruction_encoder=words, visual_encoder=vision,
                       aux_cfg=OmegaConf.create({"tasks": {}, "fusion": "attention"}))


def test_room_walls_differ_in_more_than_the_jitter():
    """Each room type's walls differ from every other's by more than the ±10 per-room jitter, so
    a frame shows which type of room it is (the off-white walls of dataset version 9 did not)."""
    walls = np.array([wall for _, wall in ROOM_STYLE.values()])
    gaps = np.abs(walls[:, None] - walls[None]).max(-1)[~np.eye(len(walls), dtype=bool)]
    assert gaps.min() > 40


def test_training_frames_carry_room_labels_evaluation_frames_do_not(tiny_dataset):  # noqa: F811
    bench = _bench(tiny_dataset)
    assert bench.room_types == ROOM_TYPES and _bench(tiny_dataset, room_labels=0).room_types == ()
    assert "room_types" not in bench.make_env("val_unseen").reset(seed=0)[0]
    env = bench.make_env("train")
    floor_hits = []
    for _ in range(12):
        obs, _ = env.reset()
        assert obs["room_types"].shape == (4, 4, len(ROOM_TYPES) + 1)
        assert np.allclose(obs["room_types"].sum(-1), 1.0)
        inner = env.unwrapped
        house = House.from_sidecar(load_sidecar(inner.sim.scene.spec.path))
        assert obs["goal_type"] == ROOM_TYPES.index(house.rooms[house.room_at(inner.goal)[0]].type)
        # the bottom row of cells shows the floor just ahead: the room the agent stands in
        here = ROOM_TYPES.index(house.rooms[house.room_at(inner.sim.state.position)[0]].type)
        floor_hits.append(obs["room_types"][-1, :, here].mean())
    assert np.mean(floor_hits) > 0.8


def test_every_step_labels_the_frame_it_shows(tiny_dataset):  # noqa: F811
    """The shares of each cell are those of the boxes the frame shows, from its own z-buffer, at
    every step of episodes that walk and turn (labels kept between steps must not go stale)."""
    env = _bench(tiny_dataset).make_env("train")
    steps = 0
    for _ in range(4):
        obs, info = env.reset()
        sim = env.unwrapped.sim
        house = House.from_sidecar(load_sidecar(sim.scene.spec.path))
        types = np.array([ROOM_TYPES.index(r.type) for r in house.rooms] + [len(ROOM_TYPES)])
        box_room = np.array([b.room for b in house.boxes])
        box_object = np.array([b.object for b in house.boxes] + [-1])
        done = False
        while not done:
            box = sim.scene.renderer.box
            box._last = None  # the frame's box ids computed afresh
            ids = box.box_ids(sim.eye, sim.state.heading, sim.sensors.rgb_camera)
            pixel = types[np.where(ids >= 0, box_room[np.maximum(ids, 0)], -1)]
            onehot = np.eye(len(ROOM_TYPES) + 1, dtype=np.float32)[pixel]
            assert np.array_equal(obs["room_types"], onehot.reshape(4, 16, 4, 16, -1).mean((1, 3)))
            shown = box_object[ids] == goal_object(house, env.unwrapped.goal)
            assert np.allclose(obs["goal_object"], shown.reshape(4, 16, 4, 16).mean((1, 3)))
            action = 2 if steps % 5 == 4 else int(info["expert_action"])
            obs, _, terminated, truncated, info = env.step(action)
            done, steps = terminated or truncated, steps + 1
    assert steps > 40


def test_the_next_room_label_is_the_room_the_expert_walks_into_next(tiny_dataset):  # noqa: F811
    """Walking the expert's actions, ``next_type`` at each step is the type of the next room the
    agent then enters, and the goal room's type once it stands in it."""
    env = _bench(tiny_dataset).make_env("train")
    hits, steps = 0, 0
    for _ in range(6):
        obs, info = env.reset()
        inner = env.unwrapped
        house = House.from_sidecar(load_sidecar(inner.sim.scene.spec.path))
        labels, rooms, done = [], [], False
        while not done:
            labels.append(int(obs["next_type"]))
            rooms.append(int(house.room_at(inner.sim.state.position)[0]))
            obs, _, terminated, truncated, info = env.step(info["expert_action"])
            done = terminated or truncated
        assert labels[-1] == obs["goal_type"]
        for t, here in enumerate(rooms):
            later = [r for r in rooms[t:] if r != here]
            entered = later[0] if later else rooms[-1]
            hits += labels[t] == ROOM_TYPES.index(house.rooms[entered].type)
            steps += 1
    assert hits / steps > 0.95


def test_the_first_turn_label_is_the_way_the_expert_turns_before_its_first_step(tiny_dataset):  # noqa: F811
    """``first_turn`` names the side the expert turns to before it walks (none where it walks
    straight on), the same at every step of the episode; evaluation splits do not carry it."""
    env = _bench(tiny_dataset).make_env("train")
    agree = 0
    for _ in range(12):
        obs, info = env.reset()
        label, turned = int(obs["first_turn"]), []
        while info["expert_action"] != 1:  # MOVE_FORWARD
            turned.append(int(info["expert_action"]))
            obs, _, _, _, info = env.step(info["expert_action"])
            assert int(obs["first_turn"]) == label
        degrees = 15 * (turned.count(2) - turned.count(3))  # TURN_LEFT, TURN_RIGHT
        want = 0 if abs(degrees) < 45 else 3 if abs(degrees) >= 135 else 1 if degrees > 0 else 2
        agree += (label == want) or (label == 3 and abs(degrees) >= 120)
    assert agree >= 10
    assert "first_turn" not in _bench(tiny_dataset).make_env("val_unseen").reset(seed=0)[0]


def test_the_goal_object_label_grows_as_the_expert_walks_up_to_it(tiny_dataset):  # noqa: F811
    """``goal_object`` shows the object whose standing spot is the goal: absent from most start
    frames, in the frame where the expert stops, and larger there than its first sight."""
    env = _bench(tiny_dataset).make_env("train")
    seen_at_stop, grew, starts = 0, 0, []
    for _ in range(8):
        obs, info = env.reset()
        shares, done = [float(obs["goal_object"].mean())], False
        while not done:
            obs, _, terminated, truncated, info = env.step(info["expert_action"])
            shares.append(float(obs["goal_object"].mean()))
            done = terminated or truncated
        first = next((s for s in shares if s > 0), 0.0)
        seen_at_stop += shares[-1] > 0
        grew += shares[-1] > first
        starts.append(shares[0] > 0)
    assert seen_at_stop >= 7 and grew >= 7 and sum(starts) <= 2


def test_room_head_is_on_where_labels_are_and_asked_for_otherwise(tiny_dataset):  # noqa: F811
    head = _policy(_bench(tiny_dataset)).room_head
    assert head is not None and head.next_type is not None and head.first_turn is not None
    assert head.object_query is None  # off unless asked for
    assert _policy(_bench(tiny_dataset), goal_object=True).room_head.object_query is not None
    assert _policy(_bench(tiny_dataset, room_labels=0)).room_head is None
    assert _policy(_bench(tiny_dataset), room_head=False).room_head is None
    with pytest.raises(UserError, match="policy.room_head=true needs RGB and room labels"):
        _policy(_bench(tiny_dataset, room_labels=0), room_head=True)
    for name in ("next_room", "first_turn", "goal_object"):
        with pytest.raises(UserError, match=f"policy.{name}=true needs the room head"):
            _policy(_bench(tiny_dataset), room_head=False, **{name: True})


@pytest.mark.parametrize("words", [(), ("next_room",), ("first_turn",), ("goal_object",)])
def test_room_head_learns_the_labels_and_the_policy_reads_it(tiny_dataset, words):  # noqa: F811
    bench = _bench(tiny_dataset, resolution=36)
    next_room = "next_room" in words
    policy = _policy(bench, next_room=next_room, first_turn="first_turn" in words,
                     goal_object="goal_object" in words)
    envs = make_vector_env(bench, "train", 1, seed=0)
    try:
        episodes = [collect(policy, envs, 2, beta=1.0, generator=torch.Generator().manual_seed(i), seed=i)
                    for i in range(4)]
    finally:
        envs.close()
    batch = episodes[0]
    instruction = policy.encode_instruction(batch.instructions)
    out = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done, valid=batch.valid)
    p_goal = out.extras["p_goal"]
    assert p_goal.shape == (*batch.valid.shape, 16) and bool(((p_goal >= 0) & (p_goal <= 1)).all())
    losses = policy.supervised_losses(out.extras, batch.obs, batch.valid)
    named = {"next_room": "next_type", "first_turn": "first_turn", "goal_object": "goal_object"}
    assert set(losses) == {"room_types", "goal_type", *(named[w] for w in words)}
    assert all(bool(torch.isfinite(v)) for v in losses.values())
    before = sum(float(v.detach()) for v in losses.values())
    optimizer = torch.optim.Adam(policy.parameters(), lr=3e-3)
    pretrain(policy, episodes, optimizer, updates=60, frames=32, seed=0)
    with torch.no_grad():
        out = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done, valid=batch.valid)
        after = sum(float(v) for v in policy.supervised_losses(out.extras, batch.obs, batch.valid).values())
    assert after < 0.7 * before
    # the action logits depend on what the head says
    policy.room_head.goal_type.bias.data += torch.linspace(-5, 5, len(ROOM_TYPES))
    with torch.no_grad():
        moved = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done,
                                valid=batch.valid)
    assert not torch.allclose(moved.logits, out.logits)
    if next_room:  # and on the next room it names at each step
        policy.room_head.next_type.bias.data += torch.linspace(-5, 5, len(ROOM_TYPES))
        with torch.no_grad():
            turned = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done,
                                     valid=batch.valid)
        assert turned.extras["p_next"].shape == p_goal.shape
        assert not torch.allclose(turned.logits, moved.logits)
    if "first_turn" in words:  # and on the way it says the route starts
        policy.room_head.first_turn.bias.data += torch.linspace(-5, 5, 4)
        with torch.no_grad():
            turned = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done,
                                     valid=batch.valid)
        assert turned.extras["first_turn"].shape == (batch.valid.shape[1], 4)
        assert not torch.allclose(turned.logits, moved.logits)
    if "goal_object" in words:  # and on where it sees the goal's object
        policy.room_head.object_score.bias.data += 3.0
        with torch.no_grad():
            turned = policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done,
                                     valid=batch.valid)
        assert turned.extras["p_object"].shape == p_goal.shape
        assert not torch.allclose(turned.logits, moved.logits)


def test_a_frozen_feature_cache_keeps_the_frames_the_room_head_reads(tiny_dataset):  # noqa: F811
    bench = _bench(tiny_dataset, resolution=36)
    policy = _policy(bench)
    policy.visual_encoder.requires_grad_(False)
    obs = bench.make_env("train").reset(seed=0)[0]
    frames = {k: torch.as_tensor(np.asarray(v))[None, None] for k, v in obs.items() if k != "instruction"}
    cached = policy.cache_visual(frames)
    assert "rgb" in cached and any(k.startswith("visual_feats/") for k in cached)
    assert policy.cache_visual(cached) is cached  # already cached: left as it is


class _Killed(Exception):
    pass


@pytest.mark.parametrize("kill_step", [0, 3])  # right after the room head's pretraining; in round 1
def test_a_killed_run_with_a_room_head_resumes_to_the_uninterrupted_result(tiny_dataset, tmp_path,  # noqa: F811
                                                                           kill_step):
    from agents_tiny import ListLogger, make_ctx

    from vln.evaluation import evaluate
    from vln.plugins.trainers import DaggerConfig
    from vln.plugins.trainers.dagger import DaggerTrainer

    bench = _bench(tiny_dataset, resolution=36)

    class KillAt(ListLogger):
        def log_metrics(self, step, metrics):
            if step == kill_step:
                raise _Killed(step)
            super().log_metrics(step, metrics)

    def run(run_dir, logger, resume):
        policy = _policy(bench)
        torch.manual_seed(123)
        cfg = DaggerConfig(iterations=2, update_size=4, epochs=1, batch_size=2, room_head_pretrain=20)
        DaggerTrainer(OmegaConf.structured(cfg)).fit(make_ctx(run_dir, policy, bench, resume=resume,
                                                              logger=logger))
        return policy

    whole_logger = ListLogger()
    whole = run(tmp_path / "a", whole_logger, resume=False)
    assert whole_logger.series("pretrain/room_head") and whole_logger.series("loss/room_types")
    with pytest.raises(_Killed):
        run(tmp_path / "b", KillAt(), resume=False)
    resumed = run(tmp_path / "b", ListLogger(), resume=True)
    a, b = whole.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert evaluate(whole, bench, "val_unseen", max_episodes=4) == evaluate(resumed, bench, "val_unseen",
                                                                            max_episodes=4)
