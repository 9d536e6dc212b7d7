"""Each auxiliary task learns, respects episode boundaries and padding, sends gradient where it
should and nowhere else, and adds exactly 0 when nothing is usable."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from aux_helpers import MOVES, build, loss_of, loss_value, one_thread, perturb, ring_rollout

from vln.errors import UserError
from vln.plugins.auxtasks.common import prepare

TASKS = ["cpca", "pbl", "gid", "adp", "progress"]
WINDOWED = ["cpca", "pbl", "gid", "adp"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    yield from one_thread()


@pytest.mark.parametrize("name", TASKS)
def test_loss_decreases_on_a_learnable_sequence(name):
    torch.manual_seed(0)
    data = ring_rollout(episode_starts=(9, 17))
    task = build(name, subsample_rate=0.5)
    optimizer = torch.optim.Adam(task.parameters(), lr=1e-2)
    initial, _ = loss_value(task, data, seed=123)
    for step in range(150):
        loss, _ = loss_of(task, data, seed=step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    final, logs = loss_value(task, data, seed=123)
    if name == "adp":
        # Most of ADP's loss is its floor (many histograms fit one start and end); it must still
        # beat the best input-blind prediction, i.e. learn more than the action frequencies.
        assert final < 0.8 * logs["marginal_kl"] < 0.8 * initial, (initial, final, logs)
    else:
        assert final < 0.5 * initial, (initial, final)
    if name == "progress":
        assert final < 0.2 * logs["constant_mse"]


@pytest.mark.parametrize("name", WINDOWED)
def test_a_window_crossing_an_episode_boundary_contributes_nothing(name):
    # Column 0: one episode over steps 0..T-2, a new one-step episode at T-1. Every term that
    # touches step T-1 (or the last action of the first episode, a_{T-2}) crosses the boundary.
    data = ring_rollout(episode_starts=())
    steps = data["valid"].shape[0]
    data["not_done"][steps - 1, 0] = False
    changed = perturb(data, (steps - 1, 0), actions_too=(slice(steps - 2, steps), 0))
    task = build(name, subsample_rate=0.7)
    before, logs_before = loss_value(task, data, seed=5)
    after, logs_after = loss_value(task, changed, seed=5)
    # CPC|A's negatives may be drawn from the new episode (legitimately); PBL's reverse half is a
    # per-step term of the new episode: compare the halves that only windows feed.
    key = {"cpca": "pos", "pbl": "forward"}.get(name)
    if key is None:
        assert after == pytest.approx(before, abs=1e-6)
    else:
        assert logs_after[key] == pytest.approx(logs_before[key], abs=1e-6)
    # ... and the same perturbation does matter once the boundary is gone (the test can fail).
    joined = {**data, "not_done": data["not_done"].clone()}
    joined["not_done"][steps - 1, 0] = True
    joined_changed = {**changed, "not_done": joined["not_done"]}
    a, logs_a = loss_value(task, joined, seed=5)
    b, logs_b = loss_value(task, joined_changed, seed=5)
    assert (logs_a[key] != logs_b[key]) if key else (a != b)


@pytest.mark.parametrize("name", TASKS)
def test_padding_is_ignored(name):
    data = ring_rollout()
    data["valid"][-4:, 0] = False
    data["valid"][-1:, 3] = False
    changed = perturb(data, (slice(-4, None), 0))
    changed["actions"][-4:, 0] = -1  # garbage actions on padding are fine
    changed["extras"]["progress_target"][-4:, 0] = float("nan")
    task = build(name)
    assert loss_value(task, changed, seed=1)[0] == pytest.approx(loss_value(task, data, seed=1)[0])


@pytest.mark.parametrize("name", TASKS)
@pytest.mark.parametrize("case", ["all_padding", "episodes_too_short"])
def test_nothing_usable_gives_exactly_zero(name, case):
    data = ring_rollout(steps=6, batch=3)
    for key in ("beliefs", "visual"):
        data[key].requires_grad_(True)
    if case == "all_padding":
        data["valid"][:] = False
    elif name == "progress":
        pytest.skip("progress has no window: one-step episodes still have targets")
    else:
        data["not_done"][:] = False  # every step starts an episode: no window of length >= 1
    task = build(name, subsample_rate=0.5)
    loss, logs = loss_of(task, data)
    if name == "pbl" and case == "episodes_too_short":  # its reverse half is per step, no window
        assert logs["forward"] == 0.0 and torch.isfinite(loss)
    else:
        assert float(loss.detach()) == 0.0
    assert all(v == v for v in logs.values())  # no NaN in the logs either
    loss.backward()
    grads = [p.grad for p in task.parameters() if p.grad is not None]
    assert all(torch.isfinite(g).all() for g in grads)


def _grads(task, data, loss_fn):
    beliefs = data["beliefs"].clone().requires_grad_(True)
    visual = data["visual"].clone().requires_grad_(True)
    loss = loss_fn(task, {**data, "beliefs": beliefs, "visual": visual})
    loss.backward()
    norm = [float(x.grad.abs().sum()) if x.grad is not None else 0.0 for x in (beliefs, visual)]
    return norm[0], norm[1]


def _full(task, data):
    return loss_of(task, data)[0]


def test_cpca_gradient_reaches_belief_and_visual_encoder():
    belief, visual = _grads(build("cpca"), ring_rollout(), _full)
    assert belief > 0 and visual > 0


def test_pbl_forward_target_is_detached_and_reverse_reaches_the_visual_encoder():
    task, data = build("pbl"), ring_rollout()

    def half(which):
        def fn(task, d):
            x = prepare(task, d["beliefs"], d["visual"], d["actions"], d["not_done"], d["valid"], {})
            return getattr(task, which)(x)
        return fn

    belief, visual = _grads(task, data, half("forward_loss"))
    assert belief > 0 and visual == 0.0  # the future frame is a target only
    belief, visual = _grads(task, data, half("reverse_loss"))
    assert belief == 0.0 and visual > 0  # the belief is a target only; φ learns to carry it


@pytest.mark.parametrize("name", ["gid", "adp"])
def test_gid_and_adp_train_belief_and_frames(name):
    belief, visual = _grads(build(name), ring_rollout(), _full)
    assert belief > 0 and visual > 0


def test_progress_trains_the_belief_only():
    belief, visual = _grads(build("progress"), ring_rollout(), _full)
    assert belief > 0 and visual == 0.0


@pytest.mark.parametrize("name", TASKS)
def test_task_learns_on_its_own_belief_when_fusion_provides_one(name):
    data = ring_rollout()
    task = build(name)
    own = torch.randn_like(data["beliefs"])
    shared, _ = loss_value(task, data)
    data_own = {**data, "beliefs": own}
    with_fusion = {**data, "extras": {**data["extras"], "aux_beliefs": {name: own}}}
    assert loss_value(task, with_fusion)[0] == pytest.approx(loss_value(task, data_own)[0])
    assert loss_value(task, with_fusion)[0] != pytest.approx(shared)
    other = {**data, "extras": {**data["extras"], "aux_beliefs": {"someone_else": own}}}
    with pytest.raises(KeyError, match="someone_else"):
        loss_of(task, other)


def test_subsampling_is_reproducible_with_a_generator_and_thins_terms():
    data = ring_rollout(steps=40, batch=8)
    dense, sparse = build("gid", subsample_rate=1.0), build("gid", subsample_rate=0.2)
    sparse.load_state_dict(dense.state_dict())
    assert loss_value(sparse, data, seed=3)[0] == loss_value(sparse, data, seed=3)[0]
    assert loss_value(sparse, data, seed=3)[0] != loss_value(sparse, data, seed=4)[0]
    assert loss_value(dense, data, seed=3)[0] == loss_value(dense, data, seed=4)[0]


def test_out_of_range_action_on_a_real_step_is_reported():
    data = ring_rollout()
    data["actions"][3, 2] = len(MOVES)
    with pytest.raises(UserError, match="step 3, episode column 2"):
        loss_of(build("gid"), data)


def test_progress_without_its_target_says_who_must_provide_it():
    data = ring_rollout()
    data["extras"] = {}
    with pytest.raises(UserError, match="geodesic_distance"):
        loss_of(build("progress"), data)


@pytest.mark.parametrize("field,value", [("subsample_rate", 0.0), ("loss_factor", -1.0), ("num_steps", 0)])
def test_bad_config_fails_at_build_time_naming_the_field(field, value):
    with pytest.raises(UserError, match=f"aux.gid.{field}"):
        build("gid", **{field: value})


def test_registration_module_does_not_import_torch():
    code = ("import sys, vln.plugins.auxtasks as a; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "names = []; a.register_aux_tasks(register=lambda n, f, c: names.append(n)); print(names)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "'cpca'" in out.stdout and "'adp_ye'" in out.stdout


def test_registry_builds_the_thesis_and_ye_options_with_their_values():
    from vln import plugin_manager

    registry = plugin_manager.load()
    expected = {"cpca": (0.5, 4, 0.2), "pbl": (0.2, 4, 0.15), "gid": (0.2, 4, 0.2), "adp": (0.2, 4, 0.2),
                "cpca_ye": (0.05, 4, 0.2), "pbl_ye": (0.15, 8, 0.2), "gid_ye": (0.1, 4, 0.2),
                "adp_ye": (0.25, 6, 0.2)}
    from omegaconf import OmegaConf
    for name, (beta, k, rate) in expected.items():
        component = registry.get("aux_tasks", name)
        cfg = OmegaConf.structured(component.config)
        task = component.build(OmegaConf.merge(cfg, {}), belief_size=16, visual_size=12, num_actions=4)
        assert (task.loss_factor, task.num_steps, task.subsample_rate) == (beta, k, rate)
    progress = registry.get("aux_tasks", "progress").build(
        OmegaConf.structured(registry.get("aux_tasks", "progress").config),
        belief_size=16, visual_size=12, num_actions=4)
    assert progress.num_steps == 0


def test_progress_target_is_remaining_over_initial_per_episode():
    from vln.plugins.auxtasks.progress import progress_target

    distance = torch.tensor([[8.0, 0.0], [6.0, 0.0], [2.0, 5.0], [4.0, float("nan")]])
    not_done = torch.tensor([[False, False], [True, True], [False, True], [True, True]])
    target = progress_target(distance, not_done)
    # column 0: a new episode starts at t = 2 (initial 2 m); column 1 starts on the goal
    assert target[:, 0].tolist() == [1.0, 0.75, 1.0, 2.0]
    assert target[:, 1].tolist() == [0.0, 0.0, 0.0, 0.0]


def test_adp_marginal_kl_is_the_loss_of_always_predicting_the_action_frequencies():
    data = ring_rollout(steps=30, episode_starts=(12,))
    task = build("adp", subsample_rate=1.0)
    k = task.num_steps
    windows = [data["actions"][t:t + k, b] for b in range(8) for t in range(30 - k)
               if not (t < 12 < t + k + 1)]  # the windows that stay inside one episode
    frequencies = torch.stack([torch.bincount(w, minlength=4) for w in windows]).float().mean(0) / k
    with torch.no_grad():
        for layer in task.head:
            if hasattr(layer, "weight"):
                layer.weight.zero_()
                layer.bias.zero_()
        task.head[-1].bias.copy_(frequencies.log())
    loss, logs = loss_value(task, data)
    assert loss == pytest.approx(logs["marginal_kl"], rel=1e-5) and loss > 0
