"""The benchmarks: ``clipfix-bench {sim,estimator,detect,system,sweep,faults}``.

``cli`` is the command and the ``sim`` and ``detect`` benches; ``estimator``,
``system``, ``sweep`` and ``faults`` are one bench each.
"""
