"""vln.distributed: 2-process gloo DDP equals one process on the same data; sharded eval; torchrun."""

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from vln import distributed

STEPS, BATCH, LR = 12, 16, 0.5
TOY = ["env=corridor", "policy=linear", "trainer=oneloop", "~encoder", "~visual"]


class TwoStage(nn.Module):
    """Driven through two methods per update, as policies are (encode, then act)."""

    def __init__(self) -> None:
        super().__init__()
        self.embed = nn.Linear(4, 8)
        self.head = nn.Linear(8, 3)
        self.unused = nn.Linear(8, 3)  # gets no gradient: DDP must not wait for it

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.embed(x))

    def classify(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(h)


def _data(step: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1000 + step)
    return torch.randn(BATCH, 4, generator=g), torch.randint(0, 3, (BATCH,), generator=g)


def _train(net: nn.Module, rank: int, world: int) -> tuple[nn.Module, list[float]]:
    model = distributed.wrap(net)
    optimizer = torch.optim.SGD(net.parameters(), lr=LR)
    losses = []
    for step in range(STEPS):
        x, y = _data(step)
        x, y = x[rank::world], y[rank::world]  # each rank its own half of the batch
        loss = nn.functional.cross_entropy(model.classify(model.encode(x)), y)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(distributed.all_reduce_mean({"loss": float(loss.detach())})["loss"])
    return model, losses


def _corridor_eval(max_episodes: int | None) -> tuple[dict, list]:
    import toy_plugin
    from omegaconf import OmegaConf

    from vln.evaluation import evaluate

    benchmark = toy_plugin.CorridorBenchmark(OmegaConf.create({"length": 6, "episodes": 7, "fail": False}), 3)
    torch.manual_seed(5)
    policy = toy_plugin._linear_policy(OmegaConf.create({"hidden": 8}), benchmark=benchmark)
    return distributed.evaluate(evaluate, policy, benchmark, "val", max_episodes=max_episodes)


def _worker(rank: int, world: int, port: int, out: str) -> None:
    # the store is the parent's, as torchrun's agent hosts it: rank 0 may exit before rank 1 is done
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), TORCHELASTIC_USE_AGENT_STORE="True")
    torch.set_num_threads(1)
    distributed.init()
    torch.manual_seed(100 + rank)  # different initial weights: DDP must start every rank from rank 0's
    model, losses = _train(TwoStage(), distributed.rank(), distributed.world())
    flat = torch.cat([p.detach().flatten() for p in model.parameters()]).tolist()
    record = {"rank": distributed.rank(), "params": flat, "losses": losses,
              "keys": sorted(model.state_dict()), "eval": _corridor_eval(None), "eval5": _corridor_eval(5)}
    Path(out, f"rank{rank}.json").write_text(json.dumps(record))
    distributed.barrier()
    distributed.shutdown()  # in the worker's own frame, not at interpreter exit


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    store = torch.distributed.TCPStore("127.0.0.1", 0, world_size=2, is_master=True, wait_for_workers=False)
    torch.multiprocessing.spawn(_worker, args=(2, store.port, str(out)), nprocs=2, join=True)
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]


def test_ddp_parameters_stay_equal_and_match_one_process(two_ranks):
    r0, r1 = two_ranks
    assert r0["params"] == r1["params"]  # bit-identical across ranks after every update
    torch.manual_seed(100)
    single, losses = _train(TwoStage(), 0, 1)  # one process, the whole batch
    expected = torch.cat([p.detach().flatten() for p in single.parameters()])
    assert torch.allclose(torch.tensor(r0["params"]), expected, atol=1e-5)
    assert r0["losses"] == pytest.approx(losses, abs=1e-5)
    assert r0["losses"][-1] < r0["losses"][0]  # it trained
    assert r0["keys"] == sorted(single.state_dict())  # checkpoints keep plain keys, no "module."


def test_sharded_evaluation_equals_one_process(two_ranks, toy):
    for key, max_episodes in (("eval", None), ("eval5", 5)):
        expected = _corridor_eval(max_episodes)
        for rank in two_ranks:  # every rank gets the merged result
            metrics, records = rank[key]
            assert metrics == pytest.approx(expected[0])
            assert [r["episode_id"] for r in records] == [r["episode_id"] for r in expected[1]]
            assert records == json.loads(json.dumps(expected[1]))


def test_wrap_is_the_module_itself_in_one_process():
    net = TwoStage()
    assert distributed.wrap(net) is net and distributed.world() == 1 and distributed.is_main()
    assert distributed.all_reduce_mean({"a": 2}) == {"a": 2.0}


def test_shard_gives_each_rank_its_own_episodes_and_envs(toy):
    from omegaconf import OmegaConf

    benchmark = toy.CorridorBenchmark(OmegaConf.create({"length": 6, "episodes": 7, "fail": False}), 0)
    ids = [e.episode_id for e in benchmark.episodes("train")]
    shards = [distributed.Shard(benchmark, r, 2, equal=True) for r in range(2)]
    assert [[e.episode_id for e in s.episodes("train")] for s in shards] == [ids[0:6:2], ids[1:6:2]]
    played = set()
    for s in shards:
        for i in range(2):  # two vector envs inside each rank
            env = s.make_env("train", rank=i, world=2)
            played.update(env.reset()[1]["episode_id"] for _ in range(len(env.episodes)))
            assert len(env.episodes) == len(ids[s.shard_rank + 2 * i::4])
    assert played == set(ids)
    clone = pickle.loads(pickle.dumps(shards[1]))  # AsyncVectorEnv pickles env makers to its workers
    assert [e.episode_id for e in clone.episodes("train")] == ids[1:6:2] and clone.name == "corridor"


def _torchrun(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "WANDB_MODE": "disabled", "VLN_DATA_DIR": str(tmp_path / "data"),
           "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "vln", "run", *TOY, "trainer.checkpoint_every=10", *overrides]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_torchrun_run_shares_rank0_run_dir(toy, vln_cli, tmp_path):
    """torchrun -m vln run: one run dir, written by rank 0; the sharded eval equals `vln eval`."""
    result = _torchrun(tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    runs = sorted(p.parent for p in (tmp_path / "outputs").rglob("results.json"))
    assert len(runs) == 1, runs  # not one timestamped dir per rank
    run = runs[0]
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "ok"
    assert (run / ".hydra").is_dir() and (run / "cli.log").is_file() and (run / "cli_rank1.log").is_file()
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logged if "loss/task" in r] == list(range(60))  # rank 0's log only
    episodes = [json.loads(line)["episode_id"] for line in (run / "episodes.jsonl").read_text().splitlines()]
    assert episodes == [f"val{i}" for i in range(8)]  # both ranks' shares, merged in split order
    single = vln_cli("eval", f"checkpoint={run}/checkpoints/final", "hydra.run.dir=single")
    assert single.returncode == 0, single.stderr[-3000:]
    assert json.loads((tmp_path / "single/results.json").read_text())["splits"] == results["splits"]

    # SIGTERM to rank 0 only: both ranks stop at the same update (no hang), resume = uninterrupted
    stopped = _torchrun(tmp_path, "trainer.signal_at=25", "hydra.run.dir=b")
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    assert json.loads((tmp_path / "b/results.json").read_text())["status"] == "preempted"
    resumed = _torchrun(tmp_path, "trainer.signal_at=25", "hydra.run.dir=b", "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = json.loads((tmp_path / "b/results.json").read_text())
    assert final["status"] == "ok" and final["splits"] == results["splits"]

    # SIGTERM during the sharded evaluation: the ranks check together and stop, resume evaluates again
    stopped = _torchrun(tmp_path, "env.signal_at_val_episode=2", "hydra.run.dir=c")
    assert stopped.returncode == 0, stopped.stderr[-3000:]
    assert json.loads((tmp_path / "c/results.json").read_text())["status"] == "preempted"
    resumed = _torchrun(tmp_path, "hydra.run.dir=c", "resume=true")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    final = json.loads((tmp_path / "c/results.json").read_text())
    assert final["status"] == "ok" and final["splits"] == results["splits"]
