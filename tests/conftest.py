"""Test-session settings: one torch thread, in this process and in the training subprocesses the
tests start. These machines have 2 shared cores; two threads per process thrash when anything else
runs (a 13 ms update becomes 200 ms), one thread does not. And ``fresh_command``, a command run in a
new interpreter, to see what it imports."""

import json
import os
import subprocess
import sys

import pytest
import torch

os.environ["OMP_NUM_THREADS"] = "1"
torch.set_num_threads(1)


@pytest.fixture
def fresh_command():
    """Run an mdcsan command in a new interpreter: ``run(argv, watch)`` gives its exit status, its
    stderr and those of the modules ``watch`` that it imported, so that a test sees what a command
    loaded before it refused (in this process other tests have imported them long before)."""
    script = ("import json, sys\nfrom mdcsan.cli import main\nstatus = main(json.loads(sys.argv[1]))\n"
              "print(json.dumps([status, [m for m in json.loads(sys.argv[2]) if m in sys.modules]]))")

    def run(argv: list[str], watch: list[str]) -> tuple[int, str, list[str]]:
        done = subprocess.run([sys.executable, "-c", script, json.dumps(argv), json.dumps(watch)],
                              capture_output=True, text=True, timeout=300)
        status, imported = json.loads(done.stdout.strip().splitlines()[-1])
        return status, done.stderr, imported

    return run
