"""Per-task beliefs fused by attention, and the trainer-side objective that adds the aux losses."""

from __future__ import annotations

import pytest
import torch
from aux_helpers import build, one_thread, ring_rollout
from omegaconf import OmegaConf

from vln.errors import UserError
from vln.interfaces import PolicyOutput
from vln.plugins.auxtasks import DEFAULT_FUSION_ENTROPY_COEF, fusion_entropy_coef
from vln.plugins.auxtasks.fusion import BeliefFusion, build_fusion
from vln.plugins.auxtasks.objective import aux_objective

NAMES = ("cpca", "gid", "adp")


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    yield from one_thread()


def _fusion(seed: int = 0) -> BeliefFusion:
    torch.manual_seed(seed)
    return BeliefFusion(input_size=10, hidden_size=16, task_names=NAMES, key_size=6)


def _inputs(steps: int = 7, batch: int = 3):
    g = torch.Generator().manual_seed(1)
    x = torch.randn(steps, batch, 10, generator=g)
    key = torch.randn(steps, batch, 6, generator=g)
    not_done = torch.ones(steps, batch, dtype=torch.bool)
    not_done[0] = False
    not_done[3, 1] = False  # column 1 starts a new episode mid-rollout
    return x, key, not_done


def test_weights_are_a_distribution_over_tasks_and_fuse_the_beliefs():
    fusion = _fusion()
    x, key, not_done = _inputs()
    out = fusion.sequence(x, key, not_done)
    assert out.per_task.shape == (3, 7, 3, 16) and out.fused.shape == (7, 3, 16)
    assert torch.allclose(out.weights.sum(-1), torch.ones(7, 3))
    assert (out.weights > 0).all()
    assert torch.allclose(out.fused, (out.weights.permute(2, 0, 1)[..., None] * out.per_task).sum(0))
    assert 0 < out.entropy.item() <= torch.log(torch.tensor(3.0)).item() + 1e-6


def test_step_by_step_matches_the_sequence_including_resets():
    fusion = _fusion()
    x, key, not_done = _inputs()
    whole = fusion.sequence(x, key, not_done)
    state = fusion.initial_state(3)
    for t in range(x.shape[0]):
        out = fusion.step(x[t], key[t], state, not_done[t])
        state = out.state
        assert torch.allclose(out.fused, whole.fused[t], atol=1e-6)
        assert torch.allclose(out.per_task, whole.per_task[:, t], atol=1e-6)
    assert torch.allclose(state, whole.state, atol=1e-6)


def test_a_reset_forgets_the_previous_episode():
    fusion = _fusion()
    x, key, not_done = _inputs()
    changed = x.clone()
    changed[:3, 1] += 3.0  # column 1's first episode
    a, b = fusion.sequence(x, key, not_done), fusion.sequence(changed, key, not_done)
    assert torch.allclose(a.per_task[:, 3:, 1], b.per_task[:, 3:, 1])
    assert not torch.allclose(a.per_task[:, :3, 1], b.per_task[:, :3, 1])


def test_entropy_bonus_lowers_the_objective_and_its_descent_spreads_the_weights():
    fusion = _fusion()
    with torch.no_grad():  # start from confident weights so there is room to spread
        fusion.key.weight.mul_(20.0)
    x, key, not_done = _inputs()
    valid = torch.ones_like(not_done)

    def objective(coef: float):
        out = fusion.sequence(x, key, not_done, valid=valid)
        policy_out = PolicyOutput(None, None, out.fused, torch.zeros(7, 3, 4), fusion.extras(out))
        total, logs = aux_objective({}, policy_out, actions=torch.zeros(7, 3, dtype=torch.long),
                                    not_done=not_done, valid=valid, fusion_entropy_coef=coef)
        return total, logs, out.entropy

    total, logs, entropy = objective(0.5)
    assert total.item() == pytest.approx(-0.5 * entropy.item())
    assert logs["fusion/entropy"] == pytest.approx(entropy.item())
    assert sum(logs[f"fusion/weight/{n}"] for n in NAMES) == pytest.approx(1.0)
    optimizer = torch.optim.SGD(fusion.parameters(), lr=0.05)
    before = entropy.item()
    for _ in range(30):
        total, _, _ = objective(0.5)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    assert objective(0.5)[2].item() > before


def test_objective_with_no_aux_task_is_an_exact_zero():
    out = PolicyOutput(None, None, torch.randn(5, 2, 16), torch.randn(5, 2, 12), {})
    total, logs = aux_objective({}, out, actions=torch.zeros(5, 2, dtype=torch.long),
                                not_done=torch.ones(5, 2, dtype=torch.bool),
                                valid=torch.ones(5, 2, dtype=torch.bool), fusion_entropy_coef=0.075)
    task_loss = torch.tensor(1.2345678)
    assert torch.equal(task_loss + total, task_loss) and logs == {}


def test_objective_weights_each_task_and_logs_under_the_convention():
    data = ring_rollout()
    tasks = {"gid": build("gid"), "adp": build("adp"), "progress": build("progress")}
    out = PolicyOutput(None, None, data["beliefs"], data["visual"], {})
    extras = {**data["extras"], "generator": torch.Generator().manual_seed(0)}
    total, logs = aux_objective(tasks, out, actions=data["actions"], not_done=data["not_done"],
                                valid=data["valid"], extras=extras)
    expected = sum(t.loss_factor * logs[f"aux/{n}"] for n, t in tasks.items())
    assert total.item() == pytest.approx(expected, rel=1e-5)
    assert logs["loss/aux"] == pytest.approx(expected, rel=1e-5)
    assert {"aux/gid/acc", "aux/adp/marginal_kl", "aux/progress/constant_mse"} <= set(logs)


def test_shared_fusion_or_no_task_builds_nothing():
    tasks = {"cpca": {"loss_factor": 0.5}, "gid": {"loss_factor": 0.2}}
    attention = build_fusion(OmegaConf.create({"tasks": tasks, "fusion": "attention"}),
                             input_size=10, hidden_size=16)
    assert isinstance(attention, BeliefFusion) and attention.task_names == ("cpca", "gid")
    assert build_fusion(OmegaConf.create({"tasks": tasks, "fusion": "shared"}),
                        input_size=10, hidden_size=16) is None
    assert build_fusion(OmegaConf.create({"tasks": {}, "fusion": "attention"}),
                        input_size=10, hidden_size=16) is None
    with pytest.raises(UserError, match="aux_fusion"):
        build_fusion(OmegaConf.create({"tasks": tasks, "fusion": "concat"}), input_size=10, hidden_size=16)


def test_entropy_coefficient_comes_from_the_run_config():
    assert fusion_entropy_coef(OmegaConf.create({})) == DEFAULT_FUSION_ENTROPY_COEF
    assert fusion_entropy_coef(OmegaConf.create({"aux_fusion_entropy_coef": 0.0})) == 0.0
