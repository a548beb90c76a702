"""Test-session settings: one torch thread, in this process and in the training subprocesses the
tests start. These machines have 2 shared cores; two threads per process thrash when anything else
runs (a 13 ms update becomes 200 ms), one thread does not."""

import os

import torch

os.environ["OMP_NUM_THREADS"] = "1"
torch.set_num_threads(1)
