"""AdaFit: the network that predicts per-neighbour weights and offsets, its config and checkpoints."""
