"""Pure compute kernels of hetsim: arrays in, arrays out, no scheduling.

Modules:
  contact   - pair and wall spring-dashpot forces (numba scalar helpers)
  grid_cpu  - uniform grid on the CPU, identical to the OpenCL build; the cell-size rule
  large     - large-small, large-large collision, merge, large-disc integration
  small_cpu - the small-disc phases (grid, collision, integration) in numba, as OpenCL's
  zorder    - Morton keys and the block transition sort
  guard     - the guard's passes: first bad disc, closest pair, mechanical energy
  metrics   - contact overlaps and the deepest contact of a state
  numba_dem - the hand-written numba DEM step the benchmarks divide by
  reference - float64 reference step of the whole coupled system (test size)
  opencl    - OpenCL C sources (small discs, grid, reduction, large discs) and their builds

This package must not import taskgraph, sim_tasks or profiles.
"""
