"""Where a scene file's discs go: explicit positions, the jittered lattice of small discs
and the random placement of large ones. Positions here are relative to the box origin
(m); ``reader.py`` adds the origin back."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from taskgraph.schema import Reader, show

from ...errors import SceneError
from ..footprint import LATTICE_CHUNK
from .fields import LARGE, MAX_DISC_PACKING, SMALL


def points(r: Reader, table: str, data: dict[str, Any], key: str, count: int) -> np.ndarray:
    """``[table].key`` as an ``(n, 2)`` array of ``count`` rows (-1: any)."""
    spec = SMALL if table == "small" else LARGE
    pos = r.field(spec[key], data.get(key), table)
    if count >= 0 and len(pos) != count:
        raise SceneError(f"{r.where}: {table}.{key} has {len(pos)} entries, expected {count}")
    return pos


def large_discs(
    r: Reader, large: dict[str, Any], width: float, height: float, origin: list[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(radii, positions, velocities)`` of the ``[large]`` table: ``(n,)`` m, ``(n, 2)``
    m relative to the origin, ``(n, 2)`` m/s."""
    r.no_unknown(LARGE, large, "large")
    if not large:
        empty = np.zeros((0, 2))
        return np.zeros(0), empty, empty.copy()
    if "count" in large:
        count = r.get(LARGE, large, "count", "large")
        rmin = r.get(LARGE, large, "radius_min", "large")
        rmax = r.get(LARGE, large, "radius_max", "large")
        if rmax < rmin:
            raise SceneError(f"{r.where}: large.radius_max ({rmax}) < large.radius_min ({rmin})")
        fill = r.get(LARGE, large, "fill_height", "large")
        fill_height = height * min(fill, 1.0)
        if rmin > min(width, height) / 2:
            raise SceneError(
                f"{r.where}: large.radius_min = {rmin:g} does not fit the box "
                f"{width:g} x {height:g} m"
            )
        if count * math.pi * rmin * rmin > MAX_DISC_PACKING * width * fill_height:
            raise SceneError(
                f"{r.where}: large.count = {show(count)} discs of at least large.radius_min = "
                f"{rmin:g} m cover more than the densest packing of the {width:g} x "
                f"{fill_height:g} m they are placed in; lower large.count or the radii"
            )
        rng = np.random.default_rng(r.get(LARGE, large, "seed", "large"))
        radii = rng.uniform(rmin, rmax, count)
        if count and radii.max() > min(width, height) / 2:
            i = int(np.argmax(radii))
            raise SceneError(
                f"{r.where}: large disc {i} has radius {radii[i]:g} m (large.radius_max = "
                f"{rmax:g}), too large for the box {width:g} x {height:g} m"
            )
        pos = _place_without_overlap(r, radii, width, fill_height, rng)
        return radii, pos, np.zeros_like(pos)
    radii = np.array(r.field(LARGE["radii"], large.get("radii"), "large"))
    pos = points(r, "large", large, "positions", len(radii)) - np.asarray(origin)
    vel = (
        points(r, "large", large, "velocities", len(radii))
        if "velocities" in large
        else np.zeros_like(pos)
    )
    return radii, pos, vel


def _place_without_overlap(r, radii, width, height, rng, tries=20000):
    """Largest first, uniform at random, rejecting overlaps (gap of 1% of the radii)."""
    order = np.argsort(-radii, kind="stable")
    placed = np.zeros((len(radii), 2))
    done: list[int] = []
    for i in order:
        rad = radii[i]
        for _ in range(tries):
            p = rng.uniform([rad, rad], [width - rad, height - rad])
            if not done:
                break
            d = np.hypot(*(placed[done] - p).T)
            if (d > 1.01 * (radii[done] + rad)).all():
                break
        else:
            raise SceneError(
                f"{r.where}: could not place {len(radii)} large discs without overlap in "
                f"{width:g} x {height:g} m; lower large.count or the radii"
            )
        placed[i] = p
        done.append(int(i))
    return placed


def small_discs(r, small, radius, width, height, large_radii, large_pos, origin):
    """``(positions, velocities)`` of the ``[small]`` table: ``(n, 2)`` m relative to the
    origin and m/s, explicit or on the lattice around the large discs."""
    r.no_unknown(SMALL, small, "small")
    if "positions" in small:
        pos = points(r, "small", small, "positions", -1) - np.asarray(origin)
        vel = (
            points(r, "small", small, "velocities", len(pos))
            if "velocities" in small
            else np.zeros_like(pos)
        )
        return pos, vel
    count = r.get(SMALL, small, "count", "small")
    r.get(SMALL, small, "layout", "small")
    packing = r.get(SMALL, small, "packing", "small")
    jitter = r.get(SMALL, small, "jitter", "small")
    rng = np.random.default_rng(r.get(SMALL, small, "seed", "small"))
    pos = lattice(r, count, packing, jitter, rng, radius, width, height, large_radii, large_pos)
    speed = r.get(SMALL, small, "speed", "small")
    angle = rng.uniform(0, 2 * math.pi, count)
    vel = speed * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return pos, vel


def lattice_shape(
    width: float, height: float, radius: float, packing: float
) -> tuple[int, int, float, float]:
    """``(nx, ny, spacing, gap)`` of the square lattice at ``packing`` in the box: sites
    across and up, their spacing and the gap between neighbours (m)."""
    spacing = radius * math.sqrt(math.pi / packing)
    gap = spacing - 2 * radius
    nx = max(0, int((width - 2 * radius) // spacing) + 1)
    ny = max(0, int((height - 2 * radius) // spacing) + 1)
    return nx, ny, spacing, gap


def refuse_lattice_overflow(
    r: Reader, small: dict[str, Any], size: tuple[float, float], radius: float
) -> None:
    """``small.count`` past the lattice's sites cannot fit, whatever the large discs."""
    if "positions" in small or not isinstance(small.get("count"), int):
        return
    count = r.get(SMALL, small, "count", "small")
    nx, ny, _, _ = lattice_shape(*size, radius, r.get(SMALL, small, "packing", "small"))
    if count > nx * ny:
        raise SceneError(
            f"{r.where}: small.count = {show(count)} discs do not fit the box at packing "
            f"{small.get('packing', 0.5)} (a lattice of {nx} x {ny} = {nx * ny} sites)"
        )


def lattice(r, count, packing, jitter, rng, radius, width, height, large_radii, large_pos):
    """The first ``count`` free sites of the jittered lattice, row by row from the bottom:
    ``(count, 2)`` positions in m relative to the box origin.

    The sites are made LATTICE_CHUNK at a time until ``count`` are free, so memory follows
    the discs placed, not the box. The generator is then advanced past the jitter of the
    sites never made: the draws, and so every position and velocity, are those of jittering
    the whole lattice at once.
    """
    nx, ny, spacing, gap = lattice_shape(width, height, radius, packing)
    total = nx * ny
    clearance = large_radii + radius * 1.01
    # Rows whose unjittered height is farther than this from a large disc's centre keep
    # all their sites: the jitter moves a site by at most jitter * gap, and the extra
    # spacing covers rounding.
    reach = clearance + jitter * gap + spacing
    base = radius + gap / 2
    row_lo = np.ceil((large_pos[:, 1] - reach - base) / spacing)
    row_hi = np.floor((large_pos[:, 1] + reach - base) / spacing)
    found: list[np.ndarray] = []
    n_found = start = 0
    while n_found < count and start < total:
        stop = min(total, start + LATTICE_CHUNK)
        row, col = np.divmod(np.arange(start, stop), nx)
        sites = np.stack([col, row], axis=1) * spacing + radius + gap / 2
        sites += rng.uniform(-jitter, jitter, sites.shape) * gap
        keep = (sites[:, 0] <= width - radius) & (sites[:, 1] <= height - radius)
        keep &= (sites >= radius).all(axis=1)
        # Each large disc is tested against the sites of the rows it can reach only.
        first = np.clip(row_lo, start // nx, (stop - 1) // nx + 1).astype(np.int64) * nx
        last = np.clip(row_hi + 1, start // nx, (stop - 1) // nx + 1).astype(np.int64) * nx
        lo, hi = np.maximum(first, start) - start, np.minimum(last, stop) - start
        for b in np.flatnonzero(lo < hi):
            a, z = lo[b], hi[b]
            keep[a:z] &= np.hypot(*(sites[a:z] - large_pos[b]).T) > clearance[b]
        found.append(sites[keep])
        n_found += len(found[-1])
        start = stop
    # One 64-bit draw per double: skip the jitter of the sites not made.
    rng.bit_generator.advance(2 * (total - start))
    if n_found < count:
        raise SceneError(
            f"{r.where}: small.count = {show(count)} discs do not fit the box at packing {packing}"
            f" around the large discs (room for {n_found})"
        )
    return np.concatenate(found)[:count] if found else np.zeros((0, 2))
