"""Train a tiny LIF actor (PopSAN's, lif-san), export it to a NIR file and read it back.

    python examples/export_to_nir.py [RUNS_DIR]      # about 8 s; needs the nir extra: pip install -e ".[nir]"

NIR (Neuromorphic Intermediate Representation) is the file other simulators and neuromorphic
hardware import; the host-side steps (normalisation, the population encoder, the decoder) travel
in its metadata, which mdcsan.read_nir gives back.
"""

import sys
from pathlib import Path

import mdcsan

runs = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs")
run = mdcsan.train_run(env="Hopper-v5", actor="lif-san", coding="pop-det", seeds=[0], total_steps=400,
                       start_steps=200, eval_every=400, eval_episodes=1, run_dir=runs / "example-lif-san",
                       force=True)
out = runs / "example-lif-san.nir"
mdcsan.export_nir(run, out, seed=0)
graph, host = mdcsan.read_nir(out)
print(f"{out}: {len(graph.nodes)} nodes ({', '.join(sorted(graph.nodes))}), {len(graph.edges)} edges; "
      f"host steps: {host.obs_norm} normalisation of {host.mean.shape[0]} observations, {host.coding} coding, "
      f"{host.timesteps} timesteps")
