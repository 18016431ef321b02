#!/usr/bin/env bash
# hetsim's GPU check: the OpenCL path on one GPU, offline, in about 6-8 minutes
# (docs/gpus.md). It also runs on PoCL alone, which is how it is tried without a GPU.
#
# Usage (from the repository root):  bash tools/gpu-check.sh [STAGE ...]
#   reference  PoCL runs of the paper scene (float32 and float64, copy mode, 200 steps)
#              into .gpucheck/ref/, made BEFORE the check on a machine with PoCL (this
#              one) at the same commit; carried to the GPU machine with .gpucheck/
#   setup      install carried wheels (.whl/*.whl) into a private folder; find the
#              GPU's OpenCL ICD library and write an ICD file for it
#   info       platforms and devices, their memory facts, hetsim's choices on each
#   micro      clock, flush, wait, map-cost and pageable/pinned copy measurements
#   paper      the paper scene for 200 steps in float32 and float64: copy, mapped and
#              (where the device has zero-copy memory) shared
#   compare    the runs against each other and against .gpucheck/ref/ (f32 within 1e-3
#              small radii, f64 within 1e-9), and their timings
#   tests      the device tests with the checked device as the only one tested
#   (default: setup info micro paper compare tests)
#
# Environment:
#   OUT                 where results go (default out/gpucheck)
#   GPU_CHECK_DEVICE    the device to check, a substring of "<platform>: <device>"
#                       (default NVIDIA; "portable" checks PoCL, as here without a GPU)
#   GPU_CHECK_STEPS     steps per paper run (default 200)
#
# What to carry to an offline GPU machine (both folders are git-ignored; see docs/gpus.md):
#   .whl/        cp312 manylinux wheels of what the machine lacks: pyopencl, pytools,
#                platformdirs, siphash24 (plotly only for reports, not needed here)
#   .gpucheck/   ref/ from the reference stage
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-$PWD/out/gpucheck}
DEVICE=${GPU_CHECK_DEVICE:-NVIDIA}
STEPS=${GPU_CHECK_STEPS:-200}
REF=.gpucheck/ref
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3)}
SITE=${GPU_CHECK_SITE:-/tmp/hetsim-gpucheck-site}
ICD=${GPU_CHECK_ICD:-/tmp/hetsim-gpucheck-icd}
mkdir -p "$OUT/runs"
exec > >(tee -a "$OUT/log.txt") 2>&1
export PYTHONUNBUFFERED=1 POCL_MAX_PTHREAD_COUNT=${POCL_MAX_PTHREAD_COUNT:-$(nproc)}
export PYTHONPATH=$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}
[ -d "$ICD" ] && [ -n "$(ls "$ICD" 2>/dev/null)" ] && export OCL_ICD_VENDORS=$ICD
STAGES=${*:-setup info micro paper compare tests}
say() { echo "=== $* ($(date +%T))"; }

paper64() {  # the paper scene in float64, as a scene file
  local f=$OUT/paper64.toml
  sed 's/^name = "paper"$/name = "paper64"\nprecision = "float64"/' sim_tasks/model/scenes/paper.toml >"$f"
  echo "$f"
}

one_run() {  # device mode scene folder
  echo "--- $4: $2 on $1"
  timeout 240 "$PY" -m sim_tasks.app.cli run --scene "$3" --steps "$STEPS" --mode "$2" \
    --device "$1" --cpu-workers 3 --checkpoint-every 0 --no-progress --force --out "$4" \
    | sed -n 1,5p
}

reference() {
  say reference
  mkdir -p "$REF"
  one_run portable copy paper "$REF/pocl_copy"
  one_run portable copy "$(paper64)" "$REF/pocl64_copy"
  git rev-parse HEAD >"$REF/commit" 2>/dev/null || true
}

setup() {
  say setup
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
  if ls .whl/*.whl >/dev/null 2>&1; then
    "$PY" -m pip install -q --no-index --no-deps --no-compile --target "$SITE" .whl/*.whl || return 1
  fi
  "$PY" -c "import pyopencl, numba, networkx; print('pyopencl', pyopencl.VERSION_TEXT)" || {
    echo "FATAL: pyopencl, numba or networkx missing (carry their wheels in .whl/)"; return 1; }
  mkdir -p "$ICD"
  local lib
  lib=$( (ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1/{print $NF}'
          ls /usr/local/nvidia/lib64/libnvidia-opencl.so.1 \
             /usr/lib/x86_64-linux-gnu/libnvidia-opencl.so.1 2>/dev/null) | head -1)
  if [ -n "$lib" ]; then
    echo "$lib" >"$ICD/nvidia.icd"
    echo "NVIDIA ICD: $lib (system vendors: $(ls /etc/OpenCL/vendors 2>/dev/null | tr '\n' ' '))"
  else
    echo "no libnvidia-opencl.so.1 on this machine: the platforms are what the loader finds"
  fi
  local pocl
  pocl=$("$PY" -c "import pocl_binary_distribution as p, os; print(os.path.dirname(p.__file__))" 2>/dev/null)
  if [ -n "$pocl" ] && [ -n "$lib" ]; then
    ls "$pocl"/lib*/libpocl.so* 2>/dev/null | head -1 >"$ICD/pocl.icd" || true
  fi
  [ -n "$(ls "$ICD")" ] && export OCL_ICD_VENDORS=$ICD
  return 0
}

info() { say info; timeout 120 "$PY" tools/gpu_check.py info "$OUT/platforms.json" | tail -40; }

micro() { say micro; timeout 150 "$PY" tools/gpu_check.py micro "$OUT/micro.json" --device "$DEVICE" --drift-s 10 | tail -60; }

paper() {
  say paper
  local p64 zero
  p64=$(paper64)
  zero=$("$PY" -c "from taskgraph import open_device; print(int(open_device('$DEVICE', pocl_threads=None).zero_copy))")
  one_run "$DEVICE" copy paper "$OUT/runs/copy"      # the first run also fills numba's cache
  one_run "$DEVICE" mapped paper "$OUT/runs/mapped"
  [ "$zero" = 1 ] && one_run "$DEVICE" shared paper "$OUT/runs/shared"
  one_run "$DEVICE" copy "$p64" "$OUT/runs/copy64"
  one_run "$DEVICE" mapped "$p64" "$OUT/runs/mapped64"
  [ "$zero" = 1 ] && one_run "$DEVICE" shared "$p64" "$OUT/runs/shared64"
  return 0
}

compare() {
  say compare
  local R=$OUT/runs
  "$PY" tools/gpu_check.py compare "$OUT/compare.json" \
    same:$R/copy,$R/mapped same:$R/copy,$R/shared same:$R/copy64,$R/mapped64 \
    same:$R/copy64,$R/shared64 f32:$REF/pocl_copy,$R/copy f64:$REF/pocl64_copy,$R/copy64 \
    | tail -60
  local status=$?
  echo "compare exit: $status"
  "$PY" tools/gpu_check.py timings "$OUT/timings.json" "$R"/* "$REF"/* | tail -12
  return $status
}

tests() {
  say tests
  HETSIM_TEST_DEVICES=$DEVICE HETSIM_DEVICE=$DEVICE timeout 300 "$PY" -m pytest -q -rfEs \
    -p no:cacheprovider --junitxml="$OUT/junit.xml" \
    tests/test_device.py tests/test_memory.py tests/test_transfers.py tests/test_kernels_opencl.py \
    "tests/test_simulation.py::test_shared_mapped_and_copy_modes_give_identical_results" \
    "tests/test_simulation.py::test_both_kernel_shapes_give_the_same_paper_state" \
    "tests/test_simulation.py::test_float32_opencl_step_tracks_the_float64_reference" \
    "tests/test_simulation.py::test_float64_opencl_step_equals_the_reference_to_round_off" \
    2>&1 | tail -30
  echo "pytest exit: ${PIPESTATUS[0]}"
}

failed=0
for s in $STAGES; do
  "$s" || { echo "stage $s failed"; failed=1; [ "$s" = setup ] && exit 1; }
done
echo "results in $OUT (log.txt, platforms.json, micro.json, compare.json, timings.json, junit.xml)"
exit $failed
