"""The model (paper Fig. 1b): the network, its fast encoders, the skills and their
targets, the puppet."""
