"""The CUDA paths: the update on a GPU (plain, compiled, bf16-mixed) against the plain one and the
CPU's, checkpoints written on a GPU resumed there and on the CPU, policies of a GPU run loaded
where no GPU is. Marked ``cuda`` and skipped where PyTorch sees no CUDA device (CI);
``benchmarks/gpu_check.sh`` runs them on a GPU machine (``pytest -m cuda tests/test_cuda.py``)."""

from __future__ import annotations

import copy
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import mdcsan
from mdcsan.actors import make_actor
from mdcsan.algorithms.td3 import TD3, TD3Config
from mdcsan.bench import benchmark
from mdcsan.cli import main
from mdcsan.config import resolve_config
from mdcsan.critics import Critics
from mdcsan.replay import Batch, RunningNorm
from mdcsan.train import prepare_run

pytestmark = [pytest.mark.cuda,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="PyTorch sees no CUDA device")]

#: A short spiking run on Hopper: checkpoints at steps 50 and 100, evaluations (policies) there too.
RUN = ["--env", "Hopper-v5", "--actor", "mdc-san", "--seeds", "0", "1", "--total-steps", "100",
       "--eval-every", "50", "--eval-episodes", "1", "--start-steps", "30", "--batch-size", "16",
       "--buffer-size", "200", "--checkpoint-every", "50", "--log-every", "25", "--no-progress", "--no-fused"]
NETS = ("actor", "critic", "actor_target", "critic_target")


def build(name: str, neuron: str | None, device: str, dtype: torch.dtype = torch.float64, small: bool = True,
          **td3_options) -> TD3:
    """A two-seed TD3 with obs 5 / act 2 (small networks) or Hopper's sizes and the default
    networks (``small=False``), the same parameters on every device (they are drawn on the CPU
    from the seeds' own generators)."""
    obs_dim, act_dim = (5, 2) if small else (11, 3)
    options = {"hidden_sizes": (16,), "timesteps": 3, "pop_size": 3, "out_pop_size": 4} if small and neuron else {}
    if neuron:
        options["neuron"] = neuron
    actor = make_actor(name, obs_dim, act_dim, seeds=(0, 1), **options).to(device, dtype)
    critic = Critics(obs_dim, act_dim, (0, 1), **({"hidden_sizes": (16, 16)} if small else {})).to(device, dtype)
    norm = RunningNorm(2, obs_dim, device)
    norm.update(torch.randn(2, obs_dim, generator=torch.Generator().manual_seed(5)).to(device))
    return TD3(actor, critic, norm, TD3Config(actor_lr=1e-3, policy_delay=1, **td3_options))


def batch(device: str, dtype: torch.dtype, seed: int, b: int = 16, obs_dim: int = 5, act_dim: int = 2):
    g = torch.Generator().manual_seed(seed)
    x = {"obs": torch.randn(2, b, obs_dim, generator=g), "next_obs": torch.randn(2, b, obs_dim, generator=g),
         "act": torch.rand(2, b, act_dim, generator=g) * 2 - 1, "rew": torch.randn(2, b, generator=g),
         "term": (torch.rand(2, b, generator=g) < 0.2).float()}
    return Batch(**{k: v.to(device, dtype) for k, v in x.items()})


def three_updates(td3: TD3, device: str, dtype: torch.dtype = torch.float64) -> list[dict[str, torch.Tensor]]:
    torch.manual_seed(0)  # the target noise, on the CPU's or the GPU's generator
    return [td3.update(batch(device, dtype, s)) for s in range(3)]


def assert_same_training(a: tuple[list, TD3], b: tuple[list, TD3], rtol: float, atol: float) -> None:
    """Metrics, parameters, targets and Adam's second moments of two runs agree (on the CPU)."""
    (m_a, td3_a), (m_b, td3_b) = a, b
    for x, y in zip(m_a, m_b, strict=True):
        assert x.keys() == y.keys() == {"critic_loss", "q_mean", "actor_loss"}
        for k in x:
            torch.testing.assert_close(y[k].cpu(), x[k].cpu(), rtol=rtol, atol=atol)
    for net in NETS:
        for p, q in zip(getattr(td3_a, net).parameters(), getattr(td3_b, net).parameters(), strict=True):
            torch.testing.assert_close(q.cpu(), p.cpu(), rtol=rtol, atol=atol)
    for opt in ("actor_opt", "critic_opt"):
        for sa, sb in zip(getattr(td3_a, opt).state.values(), getattr(td3_b, opt).state.values(), strict=True):
            torch.testing.assert_close(sb["exp_avg_sq"].cpu(), sa["exp_avg_sq"].cpu(), rtol=rtol, atol=atol * 1e-2)


@pytest.mark.parametrize("name, neuron", [("mdc-san", "dn"), ("mdc-san", "dn-learnable"), ("dan", None)])
def test_compiled_update_equals_plain_on_cuda(name, neuron):
    """TorchInductor's CUDA (Triton) graphs of both losses' gradients move every parameter, target
    and optimiser state as the plain CUDA update does (float64; three updates)."""
    plain = build(name, neuron, "cuda")
    compiled = build(name, neuron, "cuda").compile()
    runs = [(three_updates(td3, "cuda"), td3) for td3 in (plain, compiled)]
    start = build(name, neuron, "cuda")
    assert any(not torch.equal(p, q) for p, q in zip(plain.actor.parameters(), start.actor.parameters(), strict=True))
    assert all(p.is_cuda for p in compiled.actor.parameters())
    assert_same_training(*runs, rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("name, neuron", [("mdc-san", "dn"), ("dan", None)])
def test_plain_update_on_cuda_equals_the_cpu_one(name, neuron):
    """The same update on the GPU and on the CPU (float64; no target noise, so neither
    device's generator is drawn)."""
    runs = []
    for device in ("cpu", "cuda"):
        td3 = build(name, neuron, device, policy_noise=0.0)
        runs.append((three_updates(td3, device), td3))
    assert_same_training(*runs, rtol=1e-9, atol=1e-11)


def test_compiled_bf16_mixed_update_tracks_the_plain_one_on_cuda():
    """bf16-mixed on the GPU with Hopper's sizes and the default networks (the critic's products
    large enough for bf16): the compiled update's first losses are the plain one's to bf16
    accuracy, and parameters and optimiser state stay float32 on the GPU."""
    results = []
    for compiled in (False, True):
        td3 = build("mdc-san", None, "cuda", torch.float32, small=False, precision="bf16-mixed")
        if compiled:
            td3.compile()
        torch.manual_seed(0)
        results.append(td3.update(batch("cuda", torch.float32, 0, b=100, obs_dim=11, act_dim=3)))
        assert all(p.dtype == torch.float32 and p.is_cuda for net in NETS for p in getattr(td3, net).parameters())
        assert all(v.dtype == torch.float32 for s in td3.critic_opt.state.values() for v in s.values())
    plain, comp = results
    for k in ("critic_loss", "q_mean", "actor_loss"):
        assert comp[k].dtype == torch.float32
        torch.testing.assert_close(comp[k], plain[k], rtol=0.05, atol=1e-2)


def test_bench_on_cuda():
    r = benchmark(env="Hopper-v5", actor="dan", seeds=[0, 1], steps=20, warmup=100, device="cuda", fused=False,
                  eval_episodes=1, buffer_size=5000)
    assert r["device"] == "cuda" and r["seed_steps_per_s"] > 0 and r["peak_cuda_mb"] > 0


@pytest.fixture(scope="module")
def cuda_run(tmp_path_factory) -> Path:
    """A run trained on the GPU to step 100 (checkpoint and policies written there)."""
    run = tmp_path_factory.mktemp("cuda") / "run"
    assert main(["train", "--run-dir", str(run), "--device", "cuda", *RUN]) == 0
    return run


def read(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def eval_steps(run: Path) -> list[str]:
    with open(run / "evaluations.csv", newline="") as f:
        return [r["step"] for r in csv.DictReader(f)]


def test_checkpoint_written_on_cuda_resumes_on_cuda_and_on_cpu(cuda_run, tmp_path):
    """A checkpoint of a GPU run holds the GPU's generators and resumes, on the GPU and (``--device
    cpu``) on the CPU, with every parameter, target, optimiser state, statistic and replay slot the
    checkpoint's, on the device asked for (the GPU's generator restored there), and trains on."""
    state = read(cuda_run / "checkpoint.pt")
    assert state["step"] == 100 and state["config"]["device"] == "cuda"
    assert len(state["rng"]["cuda"]) == torch.cuda.device_count()
    for device in ("cuda", "cpu"):
        run = tmp_path / device
        shutil.copytree(cuda_run, run)
        cfg = resolve_config({"total_steps": 150, "device": device, "progress": False}, run)
        trainer = prepare_run(cfg, run, resume=True)
        try:
            td3 = trainer.algorithm
            assert trainer.step == 100 and td3.updates == state["td3"]["updates"]
            for net in NETS:
                for k, v in getattr(td3, net).state_dict().items():
                    assert v.device.type == device and torch.equal(v.cpu(), state["td3"][net][k]), (net, k)
            for opt in ("actor_opt", "critic_opt"):
                saved = state["td3"][opt]["state"]
                for i, s in getattr(td3, opt).state_dict()["state"].items():
                    for k, v in s.items():  # fused Adam keeps its step count on the parameters' device
                        assert v.device.type == device and torch.equal(v.cpu(), saved[i][k]), (opt, i, k)
            for k in ("count", "mean", "m2"):
                assert torch.equal(getattr(trainer.norm, k).cpu(), state["norm"][k])
            assert trainer.replay.obs.device.type == device
            assert torch.equal(trainer.replay.written.cpu(), state["replay"]["written"])
            assert int(trainer.replay.size().min()) > 16
            if device == "cuda":
                current = torch.cuda.current_device()
                assert torch.equal(torch.cuda.get_rng_state(current), state["rng"]["cuda"][current])
            assert trainer.train() == 0
        finally:
            trainer.close()
        after = read(run / "checkpoint.pt")
        assert after["step"] == 150 and after["config"]["device"] == device
        assert (after["rng"]["cuda"] is None) == (device == "cpu")
        assert eval_steps(run) == ["50", "50", "100", "100", "150", "150"]
        assert any(not torch.equal(after["td3"]["actor"][k], v) for k, v in state["td3"]["actor"].items())
        assert "resumed at step 100" in (run / "log.txt").read_text()


def test_checkpoint_from_a_machine_with_more_gpus_resumes(cuda_run, tmp_path):
    """A checkpoint holding the generators of more GPUs than this process sees (written before
    ``CUDA_VISIBLE_DEVICES`` narrowed, or outside Ray) resumes on the GPU: the generators of the
    devices seen are restored, by index."""
    run = tmp_path / "run"
    shutil.copytree(cuda_run, run)
    state = read(run / "checkpoint.pt")
    n = torch.cuda.device_count()
    other = torch.cuda.get_rng_state(0)  # any valid state
    state["rng"]["cuda"] = [*state["rng"]["cuda"], other, other]
    torch.save(state, run / "checkpoint.pt")
    trainer = prepare_run(resolve_config({"total_steps": 150, "progress": False}, run), run, resume=True)
    try:
        for i in range(n):
            assert torch.equal(torch.cuda.get_rng_state(i), state["rng"]["cuda"][i])
    finally:
        trainer.close()


def test_cpu_checkpoint_resumed_on_cuda_seeds_the_gpu_generators(tmp_path):
    """A CPU run's checkpoint holds no GPU generator; resumed on the GPU, the GPU's generators are
    seeded from the checkpoint's CPU generator: the same for the same checkpoint, different for
    runs of other seeds (not torch's fixed default for all), the CPU's own stream untouched."""
    flags = ["--env", "Hopper-v5", "--actor", "dan", "--total-steps", "60", "--eval-every", "60",
             "--eval-episodes", "1", "--start-steps", "30", "--batch-size", "16", "--buffer-size", "200",
             "--no-progress", "--no-fused"]
    states = {}
    for seeds in (("0", "1"), ("2", "3")):
        run = tmp_path / "-".join(seeds)
        assert main(["train", "--run-dir", str(run), "--seeds", *seeds, *flags]) == 0
        saved = read(run / "checkpoint.pt")["rng"]
        assert saved["cuda"] is None
        for again in (0, 1):
            cfg = resolve_config({"total_steps": 120, "device": "cuda", "progress": False}, run)
            trainer = prepare_run(cfg, run, resume=True)
            try:
                states[seeds, again] = torch.cuda.get_rng_state()
                assert torch.equal(torch.get_rng_state(), saved["torch"])
            finally:
                trainer.close()
    a, b = ("0", "1"), ("2", "3")
    assert torch.equal(states[a, 0], states[a, 1]) and torch.equal(states[b, 0], states[b, 1])
    assert not torch.equal(states[a, 0], states[b, 0])


def test_policy_of_a_cuda_run_loads_where_no_gpu_is(cuda_run):
    """``load_policy`` of a GPU run in a process that sees no GPU (``CUDA_VISIBLE_DEVICES=""``)
    gives the trained actor's actions: those of the same policy loaded here, whose actor holds
    the checkpoint's parameters of its seed and acts on the GPU as on the CPU."""
    state = read(cuda_run / "checkpoint.pt")
    obs = np.random.default_rng(0).normal(size=(4, 11))
    code = ("import json, sys, numpy as np, torch, mdcsan\n"
            "obs = np.array(json.loads(sys.argv[2]))\n"
            "acts = {s: mdcsan.load_policy(sys.argv[1], seed=s).act(obs).tolist() for s in (0, 1)}\n"
            "print(json.dumps({'cuda': torch.cuda.is_available(), 'actions': acts}))\n")
    src = str(Path(mdcsan.__file__).resolve().parents[1])
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "",
           "PYTHONPATH": os.pathsep.join(p for p in (src, os.environ.get("PYTHONPATH")) if p)}
    proc = subprocess.run([sys.executable, "-c", code, str(cuda_run), json.dumps(obs.tolist())], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["cuda"] is False
    for seed in (0, 1):
        policy = mdcsan.load_policy(cuda_run, seed=seed)
        actions = np.array(out["actions"][str(seed)])
        assert actions.shape == (4, 3) and np.isfinite(actions).all()
        np.testing.assert_allclose(actions, policy.act(obs), rtol=1e-6, atol=1e-7)
        # the policy is the checkpoint's actor member (both written at step 100)
        for k, v in policy.actor.state_dict().items():
            assert torch.equal(v, state["td3"]["actor"][k][seed:seed + 1]), k
        seen = torch.from_numpy(policy.normalize(obs)).unsqueeze(0)
        with torch.no_grad():
            on_gpu = copy.deepcopy(policy.actor).cuda()(seen.cuda())
            torch.testing.assert_close(on_gpu.cpu(), policy.actor(seen), rtol=1e-5, atol=1e-5)
