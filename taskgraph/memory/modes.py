"""The memory modes a user chooses from, and the one rule that resolves them on a device:
:func:`resolve_mode` (which mode runs, and why) and :func:`policy_for` (its policy)."""

from __future__ import annotations

from typing import Any

from ..errors import GraphError
from .copy import CopyPolicy
from .mapped import MappedPolicy
from .policy import MemoryPolicy
from .svm import SVMPolicy

#: The memory modes a user chooses from (``taskgraph.memory``'s docstring): ``shared`` is
#: the best zero-copy memory the device has, ``mapped`` and ``copy`` name one policy each.
MODES = ("shared", "mapped", "copy")


def zero_copy_policy_name(device: Any) -> str:
    """The policy that mode ``shared`` gives on ``device``, a device with host-unified
    memory: ``svm`` where it offers fine-grained buffer SVM, else ``mapped``."""
    return SVMPolicy.name if device.fine_grain_svm else MappedPolicy.name


def shared_refusal(device: Any) -> str:
    """Why ``shared`` cannot run on ``device`` (one line, naming it and the way out)."""
    return (
        f"memory mode 'shared' needs zero-copy memory, but device {device.name!r} has no "
        "host-unified memory (a discrete GPU: its buffers live in device memory, so every "
        "map would copy the whole handle); use mode 'copy', or 'mapped' (maps that copy "
        "on this device)"
    )


def _how(device: Any) -> str:
    return "fine-grained SVM" if zero_copy_policy_name(device) == "svm" else "mapped buffers"


def resolve_mode(mode: str | None, device: Any) -> tuple[str, str]:
    """The memory mode to run on ``device`` and why, as ``(mode, reason)``.

    ``mode`` None chooses: ``shared`` where the device has zero-copy memory, ``copy``
    where it has not. ``mapped`` on a device without zero-copy memory is allowed, and
    the reason says that its maps copy.

    Raises:
        GraphError: an unknown mode, or ``shared`` on a device without zero-copy memory.
    """
    if mode is not None and mode not in MODES:
        raise GraphError(f"memory mode must be one of {', '.join(MODES)}, got {mode!r}")
    if device is None:
        return mode or "shared", "no OpenCL device: every handle stays in host memory"
    unified = bool(device.zero_copy)
    if mode is None:
        if unified:
            return "shared", f"default: {device.name} has host-unified memory ({_how(device)})"
        return "copy", (
            f"default: {device.name} has no host-unified memory (a discrete GPU), so "
            "shared memory would copy every map"
        )
    if mode == "shared":
        if not unified:
            raise GraphError(shared_refusal(device))
        return mode, f"asked for; zero-copy through {_how(device)}"
    if mode == "mapped":
        if unified:
            return mode, "asked for; zero-copy maps (host-unified memory)"
        return mode, (
            f"asked for; {device.name} has no host-unified memory, so every map and "
            "unmap copies the whole handle"
        )
    return mode, "asked for; device buffers and explicit copies"


def policy_for(mode: str, device: Any) -> MemoryPolicy:
    """The policy of memory mode ``mode`` (:data:`MODES`) on ``device``: for ``shared``
    the best zero-copy one (:func:`zero_copy_policy_name`), for ``mapped``
    :class:`MappedPolicy`, for ``copy`` :class:`CopyPolicy`.

    Raises:
        GraphError: as :func:`resolve_mode`.
    """
    resolve_mode(mode, device)  # refuses what cannot run
    if mode == "shared":
        mode = zero_copy_policy_name(device)
    if mode == "svm":
        return SVMPolicy(device)
    if mode == "mapped":
        return MappedPolicy(device)
    return CopyPolicy(device)
