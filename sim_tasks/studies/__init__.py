"""Studies built on runs of the simulation: impact probes, the speed-against-error sweep,
the seed's Figure 4, and prediction by replay."""
