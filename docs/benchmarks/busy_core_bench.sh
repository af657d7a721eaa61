#!/usr/bin/env bash
# The peer comparison with the second core idle or busy (issue 16, item 5).
#
#   docs/benchmarks/busy_core_bench.sh OUT_DIR [RUNS]
#
# For each condition of core 1 (nothing; a pure Python loop; numpy copies of two 256 MB arrays,
# memory bandwidth), RUNS (default 2) runs of
#   taskset -c 0 iann-mppi bench --predictors cv,student --steps 50 --threads 1
# with the hog pinned to core 1, each run's JSON in OUT_DIR, then one line per run:
# condition, peer_ratio, cv and peer medians, the peer in inference mode, the same-work ratio.
# Needs two cores and `taskset` (util-linux).
set -euo pipefail
out=${1:?usage: busy_core_bench.sh OUT_DIR [RUNS]}
runs=${2:-2}
root=$(cd "$(dirname "$0")/../.." && pwd)
py="$root/.venv/bin/python"
mkdir -p "$out"
declare -A hogs=(
  [idle]=""
  [python_loop]="while True: pass"
  [memory_256MB]="import numpy as np
a = np.ones(2**26, np.float32); b = np.empty_like(a)
while True: np.copyto(b, a); np.copyto(a, b)"
)
hog_pid=""
stop_hog() { [[ -n "$hog_pid" ]] && kill "$hog_pid" 2>/dev/null && wait "$hog_pid" 2>/dev/null; hog_pid=""; }
trap stop_hog EXIT  # a failed bench run must not leave the hog running
for condition in idle python_loop memory_256MB; do
  for run in $(seq 1 "$runs"); do
    if [[ -n "${hogs[$condition]}" ]]; then
      taskset -c 1 "$py" -c "${hogs[$condition]}" & hog_pid=$!
      sleep 2
    fi
    taskset -c 0 "$root/.venv/bin/iann-mppi" bench --predictors cv,student --steps 50 \
      --threads 1 --json "$out/${condition}_$run.json" --force > /dev/null
    stop_hog || true
  done
done
"$py" - "$out" <<'PY'
import json, sys
from pathlib import Path
print(f"{'condition':14s} {'peer_ratio':>10s} {'cv ms':>6s} {'peer ms':>7s} "
      f"{'peer inf ms':>11s} {'ratio vs peer inf':>17s} {'same-work':>9s} {'student ms':>10s}")
for f in sorted(Path(sys.argv[1]).glob("*.json")):
    r = json.loads(f.read_text())
    print(f"{f.stem:14s} {r['peer_ratio']:10.2f} {r['cv']['median_ms']:6.2f} "
          f"{r['pytorch_mppi']['median_ms']:7.2f} "
          f"{r['pytorch_mppi_inference_mode']['median_ms']:11.2f} "
          f"{r['peer_ratio_peer_in_inference_mode']:17.2f} {r['peer_ratio_same_work']:9.2f} "
          f"{r['student']['median_ms']:10.2f}")
PY
