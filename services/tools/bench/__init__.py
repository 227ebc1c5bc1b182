"""The benchmarks: ``clipfix-bench {sim,estimator,detect,system,sweep,faults,choices,physics}``.

``cli`` is the command and the ``sim`` and ``detect`` benches; ``estimator``,
``system``, ``sweep`` and ``faults`` are one bench each. ``choices`` runs the
measurements of ``choices_micro``, ``choices_bus`` and ``choices_loop``, ``physics`` those of
``physics`` and ``physics_ablations``: each a default against its
alternative (``measurements``).
"""
