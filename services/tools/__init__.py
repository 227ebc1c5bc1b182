"""Tools that run beside or around a cell, not in it.

- ``bench``: the benchmarks, machine-readable (``clipfix-bench``);
- ``experiment``: the paper's Tables I-III (``clipfix-experiment``);
- ``replay``: a recording through the estimator again (``clipfix-replay``);
- ``record``: work on recordings, MCAP export (``clipfix-record``);
- ``render``: a recording drawn offscreen as a video (``clipfix-render``);
- ``demo``: one push into one clip (``clipfix-demo``);
- ``fuzz``: hostile payloads into a running cell (``clipfix-fuzz``).
"""
