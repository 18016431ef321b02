"""The suite's sections, one module each, named as the section: ``paper``,
``latency``, ``recording``, ``overhead``, ``scaling``, ``accuracy``, ``replay``. Each holds
``bench_<section>(config, device, progress=None) -> (section, figures)``: the section's
record for the results document and its figures (:func:`sim_tasks.bench.figures.figure`)
keyed ``<section>.<name>``. :data:`sim_tasks.bench.suite.SECTIONS` runs them in order."""
