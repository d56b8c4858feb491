"""The engine: the optimizers, one update, the jitted programs, the host loop over
stages and chunks, checkpoints and the network cache."""
