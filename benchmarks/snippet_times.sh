#!/bin/bash
# Time each runnable snippet of the docs from an empty folder, one after another, and print a line per
# snippet: name, wall seconds, exit status, command. Run it on a quiet machine (no training beside it):
#
#     bash benchmarks/snippet_times.sh > benchmarks/results/snippets/snippet-times-DATE-MACHINE.txt
#
# Uses the mdcsan on PATH and this checkout's docs, examples and results. WORK (default a new temporary
# folder) is the empty folder; its inductor cache starts empty, so fused-first-cold includes the first
# compilation. POPSAN_DIR: a PopSAN checkpoint folder (model0_e100.pt, model0_e100_mean_var.p) for the
# import-popsan and export-nir lines, skipped without it. About 17 minutes on a 2-core machine.
set -u
REPO=$(cd "$(dirname "$0")/.." && pwd)
W=${WORK:-$(mktemp -d)}
mkdir -p "$W" && cd "$W" || exit 1
export TORCHINDUCTOR_CACHE_DIR=$W/inductor-cache
R=$REPO/results/paper-main-300k
t() {
    local name=$1; shift
    local start; start=$(date +%s.%N)
    "$@" > "log_$name.txt" 2>&1
    local rc=$?
    printf '%-28s %8.1f s  rc=%d  %s\n' "$name" "$(echo "$(date +%s.%N) - $start" | bc)" "$rc" "$*"
}
echo "$(date -Is) $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2) nproc=$(nproc)"
quick=(--env Hopper-v5 --actor mdc-san --seeds 0 1 --total-steps 2000 --start-steps 1000 --eval-every 1000 --eval-episodes 2)
t quickstart-train mdcsan train "${quick[@]}" --run-dir runs/quickstart
t quickstart-eval mdcsan eval runs/quickstart --episodes 5
t quickstart-report mdcsan report runs/quickstart --out report/
awk '/^```python/{f=1; next} /^```/{if (f) exit} f' "$REPO/docs/api.md" > api_first.py
t api-first-snippet python api_first.py
for example in train_and_roll_out actor_in_your_own_loop export_to_nir; do
    t "example-$example" python "$REPO/examples/$example.py" runs
done
t experiment-dry-run mdcsan experiment paper-main --envs Hopper-v5 --seeds 0 1 2 3 4 --dry-run
short=(--env Hopper-v5 --actor mdc-san --seeds 0 --total-steps 3000 --start-steps 1000 --eval-every 3000 --eval-episodes 1 --no-progress)
t fused-first-cold mdcsan train "${short[@]}" --fused --run-dir runs/fused-cold
t fused-second-warm mdcsan train "${short[@]}" --fused --run-dir runs/fused-warm
t plain-same-run mdcsan train "${short[@]}" --no-fused --run-dir runs/plain
t bench-5seeds-3000 mdcsan bench --env Hopper-v5 --actor mdc-san --seeds 0 1 2 3 4 --steps 3000
t bench-3seeds-workers mdcsan bench --env Hopper-v5 --actor mdc-san --seeds 0 1 2 --steps 3000 --workers 2
cp -r "$R/Hopper-v5_mdc-san_pop_dn_theta-6c99cf50_seed0" runs/hopper-mdc-san
t eval-300k-10ep mdcsan eval runs/hopper-mdc-san --episodes 10
t eval-video mdcsan eval runs/hopper-mdc-san --video hopper.mp4 --seed 0
t energy-table mdcsan energy runs/hopper-mdc-san
t energy-out mdcsan energy runs/hopper-mdc-san --out energy/
t fields-table mdcsan fields runs/hopper-mdc-san
t fields-out mdcsan fields runs/hopper-mdc-san --out fields/
t report-300k mdcsan report runs/hopper-mdc-san --out report-300k/
t report-all-300k mdcsan report "$R"/*-v5_* --out report-all/
t dynamics mdcsan dynamics --out figures/
t prelearn-cluster mdcsan prelearn --cluster "$R/AntNoContactForces-v5_mdc-san_pop_dn-learnable_seeds0-2" \
    "$R/AntNoContactForces-v5_mdc-san_pop_dn-learnable_seeds3-4" --out prelearn/
if [ -n "${POPSAN_DIR:-}" ]; then
    t import-popsan mdcsan import-popsan "$POPSAN_DIR/model0_e100.pt" "$POPSAN_DIR/model0_e100_mean_var.p" \
        --env HalfCheetah-v5 --out runs/popsan
    t export-nir mdcsan export-nir runs/popsan --seed 0 --out popsan.nir
fi
printf 'tasks = ["Hopper-v5"]\nactors = ["mdc-san"]\n[train]\nseeds = [0, 1, 2, 3, 4]\ntotal_steps = 300_000\n' > one.toml
t hours-measure-1config python "$REPO/benchmarks/reproduction_hours.py" measure one.toml --steps 6000 --out hours.jsonl
t hours-table python "$REPO/benchmarks/reproduction_hours.py" table hours.jsonl
t install bash -c "python3 -m venv v && v/bin/pip install -q torch==2.13.0 -e '$REPO'"
t quickstart-train-again mdcsan train "${quick[@]}" --no-progress --run-dir runs/quickstart-again
echo "done $(date -Is)"
