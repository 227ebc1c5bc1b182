"""``clipfix-experiment``: the paper's Tables I-III and Fig. 5 from the simulated cell."""
