"""Every process's pure core: numpy and plain floats, no bus, serialisation or physics library.

- ``estimator``: the contact estimator (CEI, CCI, baselines, CUSUM), built from
  ``estimator_config``, ``running_stats`` and ``change_tests``;
- ``supervisor``: the MP graph, the diagnosis of zeta, the re-sampling rule;
- ``tracking``: the shape-tracking paths between fixtures;
- ``vision``: the vision stub's frames;
- ``view``: what the rerun view draws, as rerun entities;
- ``scoring``: a trial's detections against the truth.
"""
