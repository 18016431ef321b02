"""Data handles and the memory policies that place them.

A :class:`DataStore` maps handle names to host numpy arrays (``host``). A memory policy decides what
the OpenCL device sees for each handle, and which synchronisation tasks the graph needs
(``taskgraph.transfers``). The memory modes (:data:`MODES`, :func:`policy_for`):

* ``shared``, zero-copy memory (the seed's APU mode), only on a device that works on host
  memory in place (``CL_DEVICE_HOST_UNIFIED_MEMORY``: PoCL's CPU device, an APU):
  :class:`SVMPolicy` where the device has fine-grained buffer SVM (host and device use
  one allocation, coherent at every event, nothing mapped or copied), else
  :class:`MappedPolicy` (``USE_HOST_PTR`` buffers mapped for CPU use). Asked for on a
  device without unified memory (a discrete GPU) it is refused: there every map would
  copy the whole handle over the bus.
* ``mapped``, :class:`MappedPolicy` whatever the device: zero-copy where the memory is
  unified, a copy of the whole handle per map and unmap where it is not
  (``policy.zero_copy`` says which).
* ``copy``, :class:`CopyPolicy` (the seed's discrete-GPU mode): a device buffer beside
  each host array, which is pinned host memory (``ALLOC_HOST_PTR``, mapped once), and
  copies wherever the data flow crosses from one side to the other.

When no mode is given the default is ``shared`` where the device has zero-copy memory
and ``copy`` where it does not (:func:`resolve_mode` says why); :func:`policy_for` gives a
mode's policy, and is the one place where ``shared`` becomes SVM or mapped. Handles that only GPU
tasks use (``transfers.gpu_only_handles``) can be placed on the device alone under every
policy (``DataStore.attach(..., device_only=...)``): a plain device buffer, never mapped,
never pinned. The kernels and the tasks are the same under every policy; only the
buffers and the inserted tasks differ.

The package by concept: ``host`` (aligned arrays, the store), ``policy`` (the policy
protocol), ``svm``, ``mapped`` and ``copy`` (one policy each), ``modes`` (the modes and
their resolution).
"""

from .copy import CopyPolicy
from .host import HOST_ALIGNMENT, DataStore, aligned_copy, aligned_empty
from .mapped import MappedPolicy
from .modes import MODES, policy_for, resolve_mode, shared_refusal, zero_copy_policy_name
from .policy import MemoryPolicy
from .svm import SVMPolicy

__all__ = [
    "HOST_ALIGNMENT",
    "MODES",
    "CopyPolicy",
    "DataStore",
    "MappedPolicy",
    "MemoryPolicy",
    "SVMPolicy",
    "aligned_copy",
    "aligned_empty",
    "policy_for",
    "resolve_mode",
    "shared_refusal",
    "zero_copy_policy_name",
]
