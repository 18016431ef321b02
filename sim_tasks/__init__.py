"""The particle simulation on hetsim's task graph.

Subpackages by role: ``model`` (scene, contact model, metrics, guard, step graph,
simulation, preset scenes), ``app`` (the ``hetsim`` command and its runner), ``studies``
(impact, sweep, Figure 4, prediction) and ``bench`` (the benchmark suite). ``errors`` holds
the error classes every layer raises.
"""
