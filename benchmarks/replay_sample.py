"""Time ``ReplayStore.sample`` (batch 100) on full stores of training's size and a small one.

    python benchmarks/replay_sample.py [THREADS]

The stores are filled as long Hopper-sized runs leave them (every slot written, one episode end in
a thousand slots), written directly rather than step by step so that a million slots take seconds.
"""

import sys
import time

import torch

from mdcsan.replay import ReplayStore


def full_store(seeds: int, capacity: int, obs_dim: int = 11, act_dim: int = 3) -> ReplayStore:
    store = ReplayStore(seeds, obs_dim, act_dim, capacity)
    store.obs.normal_()
    store.act.uniform_(-1, 1)
    store.starts.fill_(True)
    store.starts[:, ::1000] = False
    store.written.fill_(capacity)
    return store


def main() -> None:
    torch.set_num_threads(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for seeds in (1, 10):
        for capacity in (5_000, 1_000_000):
            store = full_store(seeds, capacity)
            for _ in range(20):
                store.sample(100)
            n = 300
            start = time.perf_counter()
            for _ in range(n):
                store.sample(100)
            ms = (time.perf_counter() - start) / n * 1e3
            print(f"seeds {seeds:2d}  capacity {capacity:9d}  sample {ms:7.3f} ms")


if __name__ == "__main__":
    main()
