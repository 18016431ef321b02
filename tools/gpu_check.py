"""hetsim's GPU check, the Python part (tools/gpu-check.sh runs it; see docs/gpus.md).

Run from the repository root with the repository on PYTHONPATH:

    python tools/gpu_check.py info    OUT.json
    python tools/gpu_check.py micro   OUT.json [--device NAME] [--drift-s S]
    python tools/gpu_check.py compare OUT.json KIND:REF,OTHER ...   KIND: same | f32 | f64
    python tools/gpu_check.py timings OUT.json RUNDIR ...

``info`` lists platforms and devices with their memory facts and what hetsim would choose
on each (mode, kernel shape). ``micro`` measures on one device what the memory modes and
the scheduler rest on: the clock calibration and its drift, whether work starts without
a flush and what a flush costs, the CPU a wait burns, the cost of a map against the
buffer's size, and copies to and from pageable and pinned memory at the paper scene's
handle sizes. ``compare`` checks run folders (``hetsim run --out``) against each other:
``same`` bit for bit, ``f32`` small-disc and large-disc positions within 1e-3 small radii
and ``f64`` within 1e-9. ``timings`` summarises runs' step times and commands per step.
Every stage writes its JSON and prints a short version.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

#: Byte sizes of the paper scene's handles that cross sides in copy mode (float32):
#: pos_s, vel_s, force_ls (50,000 x 2 x 4), sorted_idx, perm (50,000 x 4), cell_start
#: (139,252 x 4).
PAPER_HANDLE_BYTES = {"pos_s": 400_000, "sorted_idx": 200_000, "cell_start": 557_008}

#: Largest differences allowed by compare: small- and large-disc positions, in small
#: radii. The velocities' differences are reported, not judged.
LIMITS = {"f32": 1e-3, "f64": 1e-9}


def dump(path: str | Path, data) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(data, indent=1, default=str) + "\n")
    print(json.dumps(data, indent=1, default=str)[:6000])


# -- info -----------------------------------------------------------------------------
def info(out: str) -> int:
    import pyopencl as cl

    from kernels.opencl import group_size, shape_for
    from taskgraph import describe_devices, open_device, resolve_mode
    from taskgraph.device import missing_gpu_note

    res = {"platforms": [], "devices": describe_devices(), "missing_gpu": missing_gpu_note()}
    for p in cl.get_platforms():
        res["platforms"].append({"name": p.name, "version": p.version})
    for d in res["devices"]:
        dev = open_device(name=d["name"], pocl_threads=None)
        mode, why = resolve_mode(None, dev)
        d["hetsim"] = {
            "default_mode": mode,
            "why": why,
            "kernel_shape": shape_for(dev.cl_device),
            "group_size": group_size([dev.cl_device]),
            "clock": dev.clock.as_dict(),
        }
    default = open_device(pocl_threads=None)
    res["default_device"] = {"name": default.name, "chosen_by": default.chosen_by}
    dump(out, res)
    return 0


# -- micro ----------------------------------------------------------------------------
SPIN = """
__kernel void spin(__global float *x, const int iters) {
    float v = x[get_global_id(0)];
    for (int i = 0; i < iters; ++i) v = v * 0.9999999f + 1e-7f;
    x[get_global_id(0)] = v;
}
__kernel void empty(__global float *x) { }
"""


def _median(values) -> float:
    return float(statistics.median(values))


def _copy_times(dev, nbytes: int, repeats: int = 15) -> dict:
    """Device and wall time (us) of copies of ``nbytes`` host-to-device and back, with
    pageable (numpy) and pinned (ALLOC_HOST_PTR, mapped) host memory."""
    import pyopencl as cl

    from taskgraph.memory import aligned_empty

    ctx, queue = dev.context, dev.queue
    count = nbytes // 4
    device_buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, nbytes)
    staging = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.ALLOC_HOST_PTR, nbytes)
    pinned, _ = cl.enqueue_map_buffer(
        queue, staging, cl.map_flags.READ | cl.map_flags.WRITE, 0, (count,), np.float32,
        is_blocking=True,
    )  # fmt: skip
    pageable = aligned_empty(count, np.float32)
    pinned[:] = pageable[:] = 1.0
    out = {}
    for label, host in (("pageable", pageable), ("pinned", pinned)):
        for direction in ("h2d", "d2h"):
            dev_us, wall_us, enqueue_us = [], [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                if direction == "h2d":
                    ev = cl.enqueue_copy(queue, device_buf, host, is_blocking=False)
                else:
                    ev = cl.enqueue_copy(queue, host, device_buf, is_blocking=False)
                t1 = time.perf_counter()
                ev.wait()
                t2 = time.perf_counter()
                dev_us.append((ev.profile.end - ev.profile.start) * 1e-3)
                enqueue_us.append((t1 - t0) * 1e6)
                wall_us.append((t2 - t0) * 1e6)
            out[f"{label}_{direction}"] = {
                "device_us": round(_median(dev_us), 1),
                "enqueue_us": round(_median(enqueue_us), 1),
                "wall_us": round(_median(wall_us), 1),
                "gb_s": round(nbytes / (_median(dev_us) * 1e-6) / 1e9, 2),
            }
    pinned.base.release(queue)
    queue.finish()
    return out


def micro(out: str, name: str | None = None, drift_s: float = 5.0) -> int:
    import pyopencl as cl

    from taskgraph import DataStore, MappedPolicy, now_ns, open_device

    dev = open_device(name, pocl_threads=None)
    ctx, queue = dev.context, dev.queue
    prg = cl.Program(ctx, SPIN).build()
    spin, empty = cl.Kernel(prg, "spin"), cl.Kernel(prg, "empty")
    res: dict = {"device": dev.name, "facts": dev.facts()}
    x = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 4 * 64)
    cl.enqueue_fill_buffer(queue, x, np.float32(1), 0, 4 * 64).wait()
    empty.set_args(x)

    def run_spin(iters: int):
        spin.set_args(x, np.int32(iters))
        return cl.enqueue_nd_range_kernel(queue, spin, (64,), None)

    iters = 1000  # tune a kernel of about 20 ms
    while True:
        ev = run_spin(iters)
        ev.wait()
        ms = (ev.profile.end - ev.profile.start) * 1e-6
        if ms > 2 or iters > 2**28:
            break
        iters *= 4
    iters = max(1, int(iters * 20 / max(ms, 1e-3)))

    # 1. the clock: calibrated twice, drift_s apart
    first = dev.calibrate_clock()
    time.sleep(drift_s)
    second = dev.calibrate_clock()
    span_s = (second.host_ns - first.host_ns) * 1e-9
    res["clock"] = {
        "first": first.as_dict(),
        "second": second.as_dict(),
        "drift_ns": second.offset_ns - first.offset_ns,
        "drift_ppm": (second.offset_ns - first.offset_ns) / span_s * 1e-3,
    }

    # 2. does work start without a flush, and what a flush costs
    flush = {}
    for label, do_flush in (("no_flush", False), ("flush", True)):
        ev = run_spin(max(1, iters // 20))
        if do_flush:
            queue.flush()
        t_enq = now_ns()
        time.sleep(0.02)
        ev.wait()
        flush[label + "_start_delay_ms"] = (dev.to_host_ns(ev.profile.start) - t_enq) * 1e-6
    enqueue, with_flush = [], []
    for _ in range(7):  # interleaved blocks of 200 launches
        for target, do_flush in ((enqueue, False), (with_flush, True)):
            t0 = time.perf_counter_ns()
            for _ in range(200):
                cl.enqueue_nd_range_kernel(queue, empty, (64,), None)
                if do_flush:
                    queue.flush()
            target.append((time.perf_counter_ns() - t0) / 200 * 1e-3)
            queue.finish()
    flush["enqueue_us"] = round(_median(enqueue), 2)
    flush["enqueue_and_flush_us"] = round(_median(with_flush), 2)
    flush["flush_cost_us"] = round(_median(with_flush) - _median(enqueue), 2)
    res["flush"] = flush

    # 3. does waiting spin a core?
    ev = run_spin(iters * 5)
    queue.flush()
    c0, w0 = time.thread_time(), time.perf_counter()
    ev.wait()
    wall = time.perf_counter() - w0
    res["wait_cpu"] = {
        "wall_ms": wall * 1e3,
        "thread_cpu_fraction": (time.thread_time() - c0) / wall,
    }

    # 4. a map of a USE_HOST_PTR buffer (MappedPolicy's): same memory? cost against size?
    maps = {}
    for mib in (0.004, 1, 64):
        n = max(1, int(mib * 2**18))
        s = DataStore({"x": np.ones(n, np.float32)})
        policy = MappedPolicy(dev)
        s.attach(policy)
        dev_ns, wall_us = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            mapped, mev = cl.enqueue_map_buffer(
                queue, s.buffer("x"), cl.map_flags.READ, 0, (n,), np.float32, is_blocking=True
            )
            wall_us.append((time.perf_counter() - t0) * 1e6)
            dev_ns.append(mev.profile.end - mev.profile.start)
            same = mapped.ctypes.data == s["x"].ctypes.data
            mapped.base.release(queue)
            queue.finish()
        maps[f"{mib}MiB"] = {
            "same_pointer": bool(same),
            "device_us": round(min(dev_ns) * 1e-3, 2),
            "wall_us": round(_median(wall_us), 1),
        }
    res["use_host_ptr_map"] = maps

    # 5. copies at the paper's handle sizes, pageable against pinned
    res["copies"] = {name: _copy_times(dev, nbytes) for name, nbytes in PAPER_HANDLE_BYTES.items()}
    dump(out, res)
    return 0


# -- compare ---------------------------------------------------------------------------
def load_state(run: str | Path) -> dict:
    z = np.load(Path(run) / "state.npz")
    ids = z["ids_s"]
    pos = np.empty(z["pos_s"].shape)
    vel = np.empty(z["vel_s"].shape)
    pos[ids], vel[ids] = z["pos_s"], z["vel_s"]
    radius = json.loads(str(z["fingerprint"]))["small_radius"]
    raw = {k: z[k].tobytes() for k in ("pos_s", "vel_s", "ids_s", "pos_L", "vel_L")}
    return {
        "pos": pos,
        "vel": vel,
        "pos_L": z["pos_L"].astype(float),
        "vel_L": z["vel_L"].astype(float),
        "r": radius,
        "step": int(z["step"]),
        "raw": raw,
    }


def compare(out: str, pairs: list[str]) -> int:
    res = []
    for spec in pairs:
        kind, runs = spec.split(":", 1)
        a_dir, b_dir = runs.split(",")
        if not (Path(a_dir) / "state.npz").exists() or not (Path(b_dir) / "state.npz").exists():
            res.append({"pair": spec, "result": "SKIP (missing run)"})
            continue
        a, b = load_state(a_dir), load_state(b_dir)
        same = all(a["raw"][k] == b["raw"][k] for k in a["raw"])
        vmax = max(np.abs(a["vel"]).max(), 1e-30)
        row = {
            "pair": spec,
            "steps": [a["step"], b["step"]],
            "bit_identical": same,
            "small_pos_dx_over_r": float(np.abs(a["pos"] - b["pos"]).max() / a["r"]),
            "small_vel_dv_over_vmax": float(np.abs(a["vel"] - b["vel"]).max() / vmax),
            "large_pos_dx_over_r": float(np.abs(a["pos_L"] - b["pos_L"]).max() / a["r"])
            if a["pos_L"].size
            else 0.0,
        }
        if a["step"] != b["step"]:
            ok = False
        elif kind == "same":
            ok = same
        else:
            limit = LIMITS[kind]
            ok = row["small_pos_dx_over_r"] < limit and row["large_pos_dx_over_r"] < limit
        row["result"] = "PASS" if ok else "FAIL"
        res.append(row)
    dump(out, {"limits_in_radii": LIMITS, "pairs": res})
    return 0 if all(r["result"] != "FAIL" for r in res) else 1


# -- timings ---------------------------------------------------------------------------
def timings(out: str, runs: list[str]) -> int:
    from profiles import Timeline

    res = {}
    for run in map(Path, runs):
        if not (run / "summary.json").exists():
            continue
        s = json.loads((run / "summary.json").read_text())
        tl = Timeline.load(run / "timeline.json")
        queue_lane = tl.lanes.index("opencl-queue") if "opencl-queue" in tl.lanes else -1
        skip = s.get("warmup_steps", 1)
        per_step: dict = defaultdict(lambda: defaultdict(int))
        kernel_us: dict = defaultdict(lambda: defaultdict(int))
        for e in tl.events:
            if e.step < skip or e.lane != queue_lane:
                continue
            per_step[e.step][e.kind] += 1
            if e.kind == "gpu_kernel":
                kernel_us[e.detail][e.step] += e.duration_ns
        kinds = sorted({k for st in per_step.values() for k in st})
        res[run.name] = {
            "device": s.get("device"),
            "mode": s.get("mode"),
            "memory": s.get("memory"),
            "zero_copy": s.get("zero_copy"),
            "precision": s.get("precision"),
            "step_ms": s["step_ms"],
            "commands_per_step": {
                k: statistics.median(st.get(k, 0) for st in per_step.values()) for k in kinds
            },
            "kernel_us_median": {
                k: round(statistics.median(v.values()) * 1e-3, 1) for k, v in kernel_us.items()
            },
            "clock": (tl.clock or {}).get("residual_ns"),
        }
    dump(out, res)
    for name, v in res.items():
        print(
            f"{name:16} {v['mode']:7} {v['precision']:8} median {v['step_ms']['median']:8.3f} ms"
            f"  {v['device'][:48]}"
        )
    return 0


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    cmd, target, *rest = argv
    if cmd == "info":
        return info(target)
    if cmd == "micro":
        name = rest[rest.index("--device") + 1] if "--device" in rest else None
        drift = float(rest[rest.index("--drift-s") + 1]) if "--drift-s" in rest else 5.0
        return micro(target, name, drift)
    if cmd == "compare":
        return compare(target, rest)
    if cmd == "timings":
        return timings(target, rest)
    print(__doc__)
    return 2


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main(sys.argv[1:]))
