"""``hetsim bench``: the regression-benchmark suite, its comparison with a baseline, and
the machine facts that go with a result (``docs/benchmarks.md``). The one benchmark front
end; asv (``benchmarks/``) keeps the history and calls the same sections.

The suite has six sections (:mod:`sim_tasks.bench.sections`), each a function of a
:class:`~sim_tasks.bench.config.SuiteConfig` and the device that returns
``(section, figures)``: ``paper``, ``recording``, ``overhead``, ``scaling``, ``accuracy``
and ``replay``. Every number a comparison looks at is a *figure*
(:mod:`sim_tasks.bench.figures`) in ``results["figures"]``.

Modules:

- :mod:`~sim_tasks.bench.config`: what the suite runs (``SuiteConfig``, ``QUICK``, ``FULL``);
- :mod:`~sim_tasks.bench.figures`: figures, gates, the in-run ratio rule, the targets;
- :mod:`~sim_tasks.bench.environment`: machine, packages, git commit, load meter;
- :mod:`~sim_tasks.bench.scenes`: the scaling, elastic-gas and replay scenes;
- :mod:`~sim_tasks.bench.reference`: the hand-written numba reference step;
- :mod:`~sim_tasks.bench.analysis`: where a recorded step's time went;
- :mod:`~sim_tasks.bench.sections`: one module per section;
- :mod:`~sim_tasks.bench.suite`: ``SECTIONS`` and ``run_suite``;
- :mod:`~sim_tasks.bench.results`: reading, writing and comparing results documents;
- :mod:`~sim_tasks.bench.report`: the terminal text of a run and of a comparison;
- :mod:`~sim_tasks.bench.command`: the ``hetsim bench`` options and command.
"""
