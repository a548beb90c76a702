"""Experiment grids shipped with mdcsan, one TOML file each, for ``mdcsan experiment NAME``:
``paper-main`` (Fig. 3, Table 1), ``paper-coding`` (Fig. 4) and ``paper-neuron`` (Fig. 6)."""
