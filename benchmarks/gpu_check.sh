#!/usr/bin/env bash
# The prepared GPU check (issue 23), in one run on a bare GPU machine that reaches no package
# registry: install what the image lacks from carried wheels (benchmarks/gpu_wheels.sh), run the CUDA
# tests (`pytest -m cuda tests/test_cuda.py`), then `mdcsan bench --device cuda` for mdc-san and dan at
# 10 and 1 seeds (fp32 and bf16-mixed) and at 100 seeds, all within a time budget (default 470 s):
# each step has its own timeout, a failing one is recorded and the next runs, and a bench that no
# longer fits the budget is recorded as skipped. The image's torch is used as it is.
#
# Usage: bash benchmarks/gpu_check.sh OUT_DIR      (on the GPU machine)
#        GPU_CHECK_DEVICE=cpu bash benchmarks/gpu_check.sh /tmp/gpu-check   (dry run here: tiny steps)
#
# Writes six files into OUT_DIR (few enough for what a device run brings back):
#   summary.txt   what ran, each step's status, the throughput table and the issue's goal
#   bench.jsonl   one `mdcsan bench --json` object per line, with "case" and "wall_s" added
#                 (python benchmarks/table.py OUT_DIR/bench.jsonl makes the usual table)
#   cases.jsonl   every step (install, pytest, each bench): status ok / failed / timeout / skipped,
#                 exit status, seconds, its timeout and command
#   pytest.log    the CUDA tests' output;  bench.log: every bench's stderr;  env.txt: the machine
#
# Settings (environment): GPU_CHECK_DEVICE (cuda), GPU_CHECK_BUDGET_S (470), GPU_CHECK_STEPS (1000;
# dry 20), GPU_CHECK_STEPS_100 (steps of the 100-seed benches: 500; dry 10), GPU_CHECK_WARMUP (300;
# dry 100), GPU_CHECK_FUSED (1: compiled, the default of real runs; dry 0), GPU_CHECK_BUFFER (replay
# slots per seed: training's 1M; dry 2000), GPU_CHECK_CASES (names as below, space-separated),
# GPU_CHECK_PYTEST_S (210; dry 300), GPU_CHECK_CASE_S (120), GPU_CHECK_PYTHON (python3, or the
# checkout's .venv where there is one), GPU_CHECK_WHEELS (.gpu-wheels). Bench names: ACTOR-SEEDS-PRECISION
# (fp32 or bf16), e.g. mdc-san-10-bf16, run in the order given.
# Exit status: 0 all ran and passed (the dry run: the CUDA tests skipped), 1 something failed, timed
# out or was skipped, 2 the setup failed (nothing measured).
set -uo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo" || exit 2
out=${1:-}
[ -n "$out" ] || { echo "usage: bash benchmarks/gpu_check.sh OUT_DIR" >&2; exit 2; }
mkdir -p "$out" && out=$(cd "$out" && pwd) || exit 2
start=$SECONDS
device=${GPU_CHECK_DEVICE:-cuda}
budget=${GPU_CHECK_BUDGET_S:-470}
case_cap=${GPU_CHECK_CASE_S:-120}
extra=()
if [ "$device" = cpu ]; then  # the dry run: the same steps, tiny, on a shared CPU
  steps=${GPU_CHECK_STEPS:-20}; steps_100=${GPU_CHECK_STEPS_100:-10}; warmup=${GPU_CHECK_WARMUP:-100}
  fused=${GPU_CHECK_FUSED:-0}; buffer=${GPU_CHECK_BUFFER:-2000}; pytest_cap=${GPU_CHECK_PYTEST_S:-300}
  min_case=20
  export OMP_NUM_THREADS=1
  extra+=(--threads 1)
else
  steps=${GPU_CHECK_STEPS:-1000}; steps_100=${GPU_CHECK_STEPS_100:-500}; warmup=${GPU_CHECK_WARMUP:-300}
  fused=${GPU_CHECK_FUSED:-1}; buffer=${GPU_CHECK_BUFFER:-}; pytest_cap=${GPU_CHECK_PYTEST_S:-210}
  min_case=40  # a bench needs its warm-up and compilation: one with less time left is skipped
fi
[ "$fused" = 1 ] || extra+=(--no-fused)
[ -z "$buffer" ] || extra+=(--buffer-size "$buffer")
# the goal's first (10 seeds), then 100 seeds and 1 seed, fp32 before bf16-mixed: what the budget cuts is the tail
cases=${GPU_CHECK_CASES:-"mdc-san-10-fp32 mdc-san-10-bf16 dan-10-fp32 dan-10-bf16 mdc-san-100-fp32 dan-100-fp32
  mdc-san-1-fp32 dan-1-fp32 mdc-san-100-bf16 dan-100-bf16 mdc-san-1-bf16 dan-1-bf16"}
if [ -n "${GPU_CHECK_PYTHON:-}" ]; then py=$GPU_CHECK_PYTHON
elif [ -x "$repo/.venv/bin/python" ]; then py=$repo/.venv/bin/python
else py=python3
fi
work=$(mktemp -d "${TMPDIR:-/tmp}/gpu-check.XXXXXX")
trap 'rm -rf "$work"' EXIT
rm -f "$out"/{summary.txt,bench.jsonl,cases.jsonl,pytest.log,bench.log,env.txt}
touch "$out/bench.jsonl" "$out/cases.jsonl" "$out/bench.log"

left() { echo $((budget - (SECONDS - start))); }
# record CASE STATUS RC SECONDS TIMEOUT NOTE COMMAND...: one line of cases.jsonl
record() {
  "$py" - "$@" >> "$out/cases.jsonl" <<'EOF'
import json, sys
case, status, rc, secs, limit, note, *cmd = sys.argv[1:]
print(json.dumps({"case": case, "status": status, "rc": int(rc), "seconds": int(secs),
                  "timeout_s": int(limit) if limit else None, "note": note, "command": " ".join(cmd)}))
EOF
  echo "gpu_check: $1: $2 (${4} s)${6:+: $6}"
}
summarize() {
  "$py" - "$out" "$device" "$budget" $((SECONDS - start)) <<'EOF' | tee "$out/summary.txt"
import json, sys
from pathlib import Path
out, device, budget, took = Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
cases = [json.loads(l) for l in (out / "cases.jsonl").read_text().splitlines() if l.strip()]
bench = {r["case"]: r for r in (json.loads(l) for l in (out / "bench.jsonl").read_text().splitlines() if l.strip())}
env = (out / "env.txt").read_text().splitlines() if (out / "env.txt").exists() else []
print(f"GPU check on {device}: {took} s of a {budget} s budget" + ("  [DRY RUN on the CPU: tiny steps, no GPU figures]"
                                                                  if device == "cpu" else ""))
for line in env:
    if line.startswith(("gpu:", "torch:", "python:")):
        print("  " + line)
print()
print(f"{'step':<18} {'status':<8} {'s':>5}  note")
for c in cases:
    print(f"{c['case']:<18} {c['status']:<8} {c['seconds']:>5}  {c['note']}")
if bench:
    print()
    print(f"{'bench':<18} {'seed-steps/s':>12} {'per seed':>9} {'act ms':>7} {'env ms':>7} {'update ms':>9} "
          f"{'warm-up s':>9} {'peak CUDA MB':>12}")
    for name, r in bench.items():
        t = r["time_split_s"]
        ms = {k: 1e3 * t[k] / r["steps"] for k in ("act", "env")}
        cuda = "" if r.get("peak_cuda_mb") is None else f"{r['peak_cuda_mb']:.0f}"
        print(f"{name:<18} {r['seed_steps_per_s']:>12.1f} {r['steps_per_s_per_seed']:>9.1f} {ms['act']:>7.2f} "
              f"{ms['env']:>7.2f} {r['update_ms']:>9.2f} {r['warmup_s']:>9.1f} {cuda:>12}")
print()
goal = [f"{p}: " + (f"{bench[c]['seed_steps_per_s']:.0f} ({'meets' if bench[c]['seed_steps_per_s'] >= 4000 else 'below'})"
                    if c in bench else "not measured") for c, p in (("mdc-san-10-fp32", "fp32"),
                                                                     ("mdc-san-10-bf16", "bf16-mixed"))]
print("goal of issue 23, mdc-san x10 seeds on Hopper-v5 >= 4000 seed-steps/s on one H100: " + ", ".join(goal)
      + (" [dry run: not a GPU figure]" if device == "cpu" else ""))
dry_skip = device == "cpu" and any(c["case"] == "pytest" and c["status"] == "skipped" for c in cases)
bad = [c["case"] for c in cases if c["status"] != "ok" and not (dry_skip and c["case"] == "pytest")]
print(("all steps ok" if not bad else f"not ok: {', '.join(bad)}")
      + (" (the CUDA tests skipped: no GPU in a dry run)" if dry_skip else ""))
EOF
}
setup_failed() {
  record setup failed 1 $((SECONDS - start)) "" "$1"
  summarize
  exit 2
}

# ----- setup: the wheels the image lacks, the checkout's code ------------------------------------
echo "gpu_check: device $device, budget $budget s, python $py"
if "$py" -c "import gymnasium, mujoco" 2>/dev/null; then
  note="gymnasium and mujoco already importable: no wheels installed"
else
  wheels=${GPU_CHECK_WHEELS:-$repo/.gpu-wheels}
  ls "$wheels"/*.whl >/dev/null 2>&1 || setup_failed "gymnasium/mujoco missing and no wheels in .gpu-wheels: run \
bash benchmarks/gpu_wheels.sh where pip reaches PyPI, then copy .gpu-wheels beside the checkout"
  tag=$("$py" -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')
  want=$(cat "$wheels/PYTHON_TAG" 2>/dev/null || echo unknown)
  [ "$tag" = "$want" ] || setup_failed "the wheels in .gpu-wheels are for $want but $py is $tag: fetch them for \
this Python with GPU_WHEELS_PYTHON=$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])') bash benchmarks/gpu_wheels.sh"
  [ "$(uname -m)" = x86_64 ] || setup_failed "the wheels are for x86_64, this machine is $(uname -m)"
  "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --disable-pip-version-check \
    --target "$work/site" "$wheels"/*.whl > "$work/pip.log" 2>&1 || setup_failed "pip install of .gpu-wheels failed: \
$(tail -3 "$work/pip.log" | tr '\n"' ' _')"
  export PYTHONPATH="$work/site"
  note="installed $(ls "$wheels"/*.whl | wc -l) wheels from $wheels into a temporary folder"
fi
export PYTHONPATH="$repo/src${PYTHONPATH:+:$PYTHONPATH}"  # this checkout's mdcsan, whatever is installed
"$py" - "$device" > "$out/env.txt" 2> "$work/env.err" <<'EOF' || setup_failed "the environment is not usable: $(tail -2 "$work/env.err" | tr '\n"' ' _')"
import platform, subprocess, sys
import gymnasium, mujoco, numpy, torch
import mdcsan
print(f"python: {sys.version.split()[0]} ({sys.executable})")
print(f"torch: {torch.__version__}, CUDA {torch.version.cuda}, cuda available: {torch.cuda.is_available()}")
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print(f"gpu: {p.name}, {p.total_memory / 2**30:.1f} GiB, {p.multi_processor_count} SMs, "
          f"capability {p.major}.{p.minor}, {torch.cuda.device_count()} device(s)")
else:
    print("gpu: none")
print(f"packages: numpy {numpy.__version__}, gymnasium {gymnasium.__version__}, mujoco {mujoco.__version__}, "
      f"mdcsan {mdcsan.__version__} from {mdcsan.__file__}")
print(f"machine: {platform.platform()}, {platform.machine()}")
try:
    print(subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total,clocks.max.sm",
                          "--format=csv,noheader"], capture_output=True, text=True, timeout=20).stdout.strip())
except (OSError, subprocess.SubprocessError):
    pass
env = gymnasium.make("Hopper-v5")
env.reset(seed=0)
env.step(env.action_space.sample())
if sys.argv[1] == "cuda" and not torch.cuda.is_available():
    sys.exit("--device cuda asked for but PyTorch sees no CUDA device")
EOF
record setup ok 0 $((SECONDS - start)) "" "$note"
cat "$out/env.txt"

# ----- the CUDA tests ------------------------------------------------------------------------------
t=$(( $(left) - 60 < pytest_cap ? $(left) - 60 : pytest_cap ))
cmd=("$py" -m pytest -m cuda tests/test_cuda.py -v -rs -p no:cacheprovider --durations=0)
if ! "$py" -c "import pytest" 2>/dev/null; then
  record pytest failed 1 0 "" "pytest is not installed: put its wheel in .gpu-wheels" "${cmd[@]}"
elif [ "$t" -lt 30 ]; then
  record pytest skipped 0 0 "" "no time left" "${cmd[@]}"
else
  t0=$SECONDS
  timeout -k 10 "$t" "${cmd[@]}" > "$out/pytest.log" 2>&1
  rc=$?
  last=$(grep -E '(passed|failed|skipped|error|no tests ran)' "$out/pytest.log" | tail -1 | sed 's/=//g; s/^ *//; s/ *$//')
  case $rc in
    0) if grep -q passed <<< "$last"; then status=ok; else status=skipped; fi ;;
    124|137) status=timeout; last="stopped after $t s; ${last}" ;;
    *) status=failed ;;
  esac
  record pytest "$status" "$rc" $((SECONDS - t0)) "$t" "$last" "${cmd[@]}"
fi

# ----- the benches -----------------------------------------------------------------------------------
for name in $cases; do
  precision=${name##*-}; rest=${name%-*}; seeds=${rest##*-}; actor=${rest%-*}
  [ "$precision" = bf16 ] && precision=bf16-mixed
  n=$steps; [ "$seeds" -ge 100 ] && n=$steps_100
  cmd=("$py" -m mdcsan.cli bench --env Hopper-v5 --actor "$actor" --seeds $(seq -s " " 0 $((seeds - 1))) --precision "$precision"
       --steps "$n" --warmup "$warmup" --eval-episodes 1 --device "$device" --json "${extra[@]}")
  l=$(left)
  if [ "$l" -lt "$min_case" ]; then
    record "$name" skipped 0 0 "" "out of time: $l s of the budget left" "${cmd[@]}"
    continue
  fi
  t=$(( l - 15 < case_cap ? l - 15 : case_cap ))  # timeout -k 10 may overrun it by 10 s
  t0=$SECONDS
  timeout -k 10 "$t" "${cmd[@]}" > "$work/$name.json" 2> "$work/$name.err"
  rc=$?
  { echo "=== $name (exit $rc, $((SECONDS - t0)) s): ${cmd[*]}"; cat "$work/$name.err"; } >> "$out/bench.log"
  if [ "$rc" = 0 ] && "$py" - "$work/$name.json" "$name" $((SECONDS - t0)) >> "$out/bench.jsonl" <<'EOF'
import json, sys
lines = [l for l in open(sys.argv[1]).read().splitlines() if l.startswith("{")]
r = json.loads(lines[-1])
print(json.dumps({"case": sys.argv[2], "wall_s": int(sys.argv[3]), **r}))
EOF
  then
    record "$name" ok 0 $((SECONDS - t0)) "$t" "$(tail -1 "$out/bench.jsonl" | "$py" -c 'import json, sys; print("%.1f seed-steps/s" % json.load(sys.stdin)["seed_steps_per_s"])')" "${cmd[@]}"
  elif [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
    record "$name" timeout "$rc" $((SECONDS - t0)) "$t" "stopped after $t s" "${cmd[@]}"
  else
    record "$name" failed "$rc" $((SECONDS - t0)) "$t" "$(grep -v '^\s*$' "$work/$name.err" | tail -1 | cut -c1-200)" "${cmd[@]}"
  fi
done

summarize
# the dry run has no GPU for the tests to run on: there they are skipped, and that is all right
"$py" -c 'import json, sys; cases = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
sys.exit(any(c["status"] != "ok" and not (sys.argv[2] == "cpu" and c["case"] == "pytest" and c["status"] == "skipped")
             for c in cases))' "$out/cases.jsonl" "$device"
