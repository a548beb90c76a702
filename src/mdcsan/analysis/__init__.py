"""Analysis of run folders and neurons: statistics, the paper's figures and table, neuron dynamics,
clustering of pre-learned dynamic-neuron parameters, energy."""
