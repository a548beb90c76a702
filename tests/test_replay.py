"""Replay storage (one copy of each observation) and running observation statistics."""

import numpy as np
import pytest
import torch

from mdcsan.replay import NORM_EPS, Batch, ReplayStore, RunningNorm


def fill(store, episodes, obs_dim=3, act_dim=2, seed=0):
    """Write real-shaped episodes to every seed; return the list of (obs, act, rew, term, next)."""
    rng = np.random.default_rng(seed)
    e = store.n_seeds
    transitions = [[] for _ in range(e)]
    obs = torch.tensor(rng.normal(size=(e, obs_dim)))
    store.begin(obs)
    for length, terminal in episodes:
        for t in range(length):
            act = torch.tensor(rng.uniform(-1, 1, (e, act_dim)))
            rew = torch.tensor(rng.normal(size=e))
            nxt = torch.tensor(rng.normal(size=(e, obs_dim)))
            term = torch.full((e,), float(terminal and t == length - 1))
            store.add(act, rew, term, nxt)
            for k in range(e):
                transitions[k].append((obs[k], act[k], rew[k], term[k], nxt[k]))
            obs = nxt
        obs = torch.tensor(rng.normal(size=(e, obs_dim)))
        store.begin(obs)
    return transitions


def as_key(*tensors):
    return tuple(np.round(torch.cat([t.reshape(-1).float() for t in tensors]).numpy(), 5))


def test_samples_are_exactly_the_stored_transitions():
    store = ReplayStore(2, 3, 2, capacity=1000)
    transitions = fill(store, [(5, True), (7, False), (4, True)])
    assert store.size().tolist() == [16, 16]
    batch = store.sample(500, torch.Generator().manual_seed(0))
    for k in range(2):
        known = {as_key(*tr) for tr in transitions[k]}
        seen = {as_key(batch.obs[k, i], batch.act[k, i], batch.rew[k, i], batch.term[k, i],
                       batch.next_obs[k, i]) for i in range(500)}
        assert seen <= known
        assert len(seen) == 16  # every transition reachable, none across an episode boundary
    assert batch.term.sum() > 0


def test_sample_is_a_batch_of_the_documented_shapes():
    store = ReplayStore(2, 3, 4, capacity=50)
    fill(store, [(6, True)], act_dim=4)
    batch = store.sample(7, torch.Generator().manual_seed(0))
    assert isinstance(batch, Batch) and batch._fields == ("obs", "next_obs", "act", "rew", "term")
    assert [tuple(t.shape) for t in batch] == [(2, 7, 3), (2, 7, 3), (2, 7, 4), (2, 7), (2, 7)]
    assert all(t.dtype == torch.float32 for t in batch)


def test_sampling_an_empty_store_raises_instead_of_looping():
    with pytest.raises(RuntimeError, match="empty replay store"):
        ReplayStore(2, 3, 2, capacity=10).sample(4)
    # a two-slot ring: the next episode's first observation overwrites the only transition's start
    store = ReplayStore(1, 3, 2, capacity=2)
    fill(store, [(1, True)])
    assert int(store.size()[0]) == 0
    with pytest.raises(RuntimeError, match="empty replay store"):
        store.sample(4)


def test_one_copy_of_each_observation():
    store = ReplayStore(1, 3, 2, capacity=100)
    fill(store, [(10, True)])
    # 11 observations of the episode + the first of the next: 12 slots, 10 transitions
    assert int(store.written[0]) == 12 and int(store.size()[0]) == 10
    assert store.obs.shape == (1, 100, 3)  # no second next_obs array


def test_ring_overwrites_oldest():
    store = ReplayStore(1, 3, 2, capacity=8)
    transitions = fill(store, [(20, False)])
    batch = store.sample(300, torch.Generator().manual_seed(1))
    seen = {as_key(batch.obs[0, i], batch.act[0, i]) for i in range(300)}
    recent = {as_key(o, a) for o, a, *_ in transitions[0][-6:]}
    assert seen <= recent and len(seen) >= 6 - 1


def test_running_norm_matches_numpy():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(50, 2, 4))
    norm = RunningNorm(2, 4)
    for x in data:
        norm.update(torch.tensor(x))
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-10)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10)
    obs = torch.tensor(data[:3].transpose(1, 0, 2), dtype=torch.float32)  # [E, B, obs]
    expected = np.clip((data[:3].transpose(1, 0, 2) - data.mean(0)[:, None]) / np.sqrt(data.var(0)[:, None] + NORM_EPS),
                       -3, 3)
    np.testing.assert_allclose(norm.normalize(obs).numpy(), expected, rtol=1e-5, atol=1e-5)
    big = torch.full((2, 1, 4), 1e3)
    assert norm.normalize(big).max() == 3.0


def test_masked_norm_update_only_touches_masked_seeds():
    norm = RunningNorm(2, 1)
    norm.update(torch.tensor([[1.0], [5.0]]))
    norm.update(torch.tensor([[3.0], [100.0]]), torch.tensor([True, False]))
    assert norm.count[:, 0].tolist() == [2, 1]
    assert norm.mean[:, 0].tolist() == [2.0, 5.0]


def test_ant_scale_memory_fits_five_gigabytes():
    """10 seeds x 1M transitions of Ant-v5 (105-dim observations, 8-dim actions) in at most 5 GB:
    measured on a small store, bytes scale linearly with capacity and seeds."""
    small = ReplayStore(2, 105, 8, capacity=1000)
    per_slot_and_seed = small.nbytes() / (2 * 1000)
    assert per_slot_and_seed == 105 * 4 + 8 * 4 + 4 + 4 + 1  # one observation per slot, not two
    assert 10 * 1_000_000 * per_slot_and_seed <= 5e9
