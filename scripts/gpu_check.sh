#!/usr/bin/env bash
# The GPU numbers in one call, on a GPU machine with no network: run from the repository root, it
#   env      installs the carried wheels (.whl/, from `make gpu-wheels`) into a temporary site directory and
#            checks every requirement (scripts/gpu_wheels.py);
#   table    benchmarks/throughput.py --gpu-table: the seven paper backbones at batch 8 and 32 (bf16 autocast,
#            fused Adam, CNNs channels-last) against the chip's measured bf16 matmul rate;
#   loaders  the batched device-side augmentation against the per-item loader, both tasks, one worker per core;
#   compile  one backbone eager and with model.compile=true: compile time and steady-state step;
#   smoke    20 training steps of data=sample for both tasks through train.py on the GPU, to metrics.json;
#   report   benchmarks/gpu_report.py: everything as JSON and Markdown, with the cost plan of the paper's grids.
# Each part has its own time budget (a part that overruns is stopped and the next one starts) and all of them
# fit in 8 minutes. Files go to $OUT (or --out DIR): throughput.json (what `sweeps plan --throughput` reads),
# loaders.json, compile.json, gpu_check.json, gpu_check.md and gpu_check.log. It exits 0 only if every part
# passed its checks.
#
#   scripts/gpu_check.sh [--dry-run] [--out DIR] [--wheels DIR] [--only PART,...] [--budget PART=SECONDS ...]
#
# --dry-run does the same on the CPU at tiny sizes with the tiny backbones (and torch.compile's eager backend),
# into outputs/gpu_check_dry_run unless told otherwise: tests/test_gpu_check.py runs it. docs/performance.md has the call that runs it on a lent machine.
set -uo pipefail
cd "$(dirname "$0")/.." || exit 2

usage() { sed -n '2,/^set -uo/p' "$0" | sed '$d; s/^# \{0,1\}//'; }
die() { echo "error: $*" >&2; exit 2; }

DRY=0 OUT_DIR=${OUT:-} WHEELS=.whl ONLY=""
declare -A BUDGET=([env]=40 [table]=140 [loaders]=55 [compile]=105 [smoke]=70 [report]=40)
DEADLINE=460  # 7 min 40 s, and 10 s of grace for a part that ignores SIGTERM: under 8 minutes in all
declare -A ASKED=()
while (($#)); do
  case $1 in
    --dry-run) DRY=1 ;;
    --out) OUT_DIR=${2:?--out needs a folder}; shift ;;
    --wheels) WHEELS=${2:?--wheels needs a folder}; shift ;;
    --only) ONLY=${2:?--only needs parts, e.g. table,compile}; shift ;;
    --budget) [[ ${2:-} =~ ^([a-z]+)=([0-9]+)$ ]] || die "--budget expects PART=SECONDS, got '${2:-}'"
              ASKED[${BASH_REMATCH[1]}]=${BASH_REMATCH[2]}; shift ;;
    -h|--help) usage; exit 0 ;;
    *) die "unknown argument '$1' (see scripts/gpu_check.sh --help)" ;;
  esac
  shift
done
((DRY)) && [[ -z $OUT_DIR ]] && OUT_DIR=outputs/gpu_check_dry_run
[[ -n $OUT_DIR ]] || die "no output folder: set OUT or pass --out DIR"
if ((DRY)); then  # a loaded 2-core CI machine: generous budgets; the test's own timeout bounds the whole
  BUDGET=([env]=120 [table]=300 [loaders]=300 [compile]=300 [smoke]=300 [report]=200)
  DEADLINE=1500
fi
for p in "${!ASKED[@]}"; do
  [[ -v BUDGET[$p] ]] || die "--budget: no part '$p' (parts: ${!BUDGET[*]})"
  BUDGET[$p]=${ASKED[$p]}
done
for p in ${ONLY//,/ }; do [[ -v BUDGET[$p] ]] || die "--only: no part '$p' (parts: ${!BUDGET[*]})"; done

mkdir -p "$OUT_DIR" || die "cannot create $OUT_DIR"
OUT_DIR=$(cd "$OUT_DIR" && pwd)
rm -f "$OUT_DIR"/{throughput,loaders,compile,gpu_check}.json "$OUT_DIR"/gpu_check.{md,log}
WORK=$(mktemp -d "${TMPDIR:-/tmp}/gpu_check.XXXXXX")
exec > >(tee -a "$OUT_DIR/gpu_check.log") 2>&1
TEE=$!
exec 3>&1 4>&2
trap 'exec 1>&- 2>&- 3>&- 4>&-; wait "$TEE"; rm -rf "$WORK"' EXIT

PY=${PYTHON:-}
if [[ -z $PY ]]; then if [[ -x .venv/bin/python ]]; then PY=.venv/bin/python; else PY=python3; fi; fi
NCPU=$(nproc)
export PY WORK OUT_DIR WHEELS NCPU DRY
export PYTHONUNBUFFERED=1 HF_HUB_OFFLINE=1 GEO_TRANSFER_CACHE=$WORK/cache GEO_TRANSFER_LOGS=$WORK/runs
export PYTHONPATH=$WORK/site${PYTHONPATH:+:$PYTHONPATH}
if ((DRY)); then
  export DEVICE=cpu TRAINER=cpu STEPS=1 SMOKE_STEPS=2 WORKERS=1 SMOKE_WORKERS=1 BATCH=2 SMOKE_BACKBONE=tiny_resnet
  tiny="--conv-channels 16 32 --head-hidden 32 32"  # the tiny backbones' sizes (as experiment=mini_study)
  export TABLE_ARGS="--backbones tiny_resnet tiny_vit --table-batch-sizes 2 $tiny" GRIDS=mini_study
  export COMPILE_ARGS="--backbones tiny_resnet --table-batch-sizes 2 --compile-backend eager $tiny"
else
  # The smoke runs' loaders start 3 x SMOKE_WORKERS processes for a few batches: fewer than the benchmarks' one per core.
  export DEVICE=cuda TRAINER=gpu STEPS=20 SMOKE_STEPS=20 WORKERS=$NCPU SMOKE_WORKERS=4 BATCH=32 SMOKE_BACKBONE=clip_vitb32
  export TABLE_ARGS="" COMPILE_ARGS="--backbones dino_vitb16 --table-batch-sizes 32" GRIDS=""
fi
# The KITTI loader case needs the real slice, which does not travel with the tree: point this at one to add it.
export SHARED_DATA=${GPU_CHECK_SHARED_DATA:-$WORK/no-shared-data}

part_env() {
  if compgen -G "$WHEELS/*.whl" >/dev/null; then
    "$PY" scripts/gpu_wheels.py install --wheels "$WHEELS" --target "$WORK/site" || return
  elif ((!DRY)); then
    echo "error: no wheels in $WHEELS: run make gpu-wheels here and carry $WHEELS with the call" >&2; return 1
  fi
  command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version,clocks.sm,clocks.max.sm \
    --format=csv
  "$PY" scripts/gpu_wheels.py check --json "$WORK/env.json"
}
part_table() {
  # shellcheck disable=SC2086
  "$PY" benchmarks/throughput.py --gpu-table --device "$DEVICE" --steps "$STEPS" --workers "$WORKERS" $TABLE_ARGS \
    --json "$OUT_DIR/throughput.json"
}
part_loaders() {
  "$PY" benchmarks/throughput.py --loader-paths --device "$DEVICE" --workers "$WORKERS" --loader-batch-size "$BATCH" \
    --shared-data "$SHARED_DATA" --json "$OUT_DIR/loaders.json"
}
part_compile() {
  # shellcheck disable=SC2086
  "$PY" benchmarks/throughput.py --gpu-table --device "$DEVICE" --steps "$STEPS" --workers "$WORKERS" --compile both \
    $COMPILE_ARGS --json "$OUT_DIR/compile.json"
}
part_smoke() {
  local tiny=()
  ((DRY)) && tiny=('encoder.conv_channels=[16,32]' 'task.head.hidden=[32,32]' data.tile_stride=128)
  "$PY" train.py -m task=rigid,fmatrix data=sample backbone="$SMOKE_BACKBONE" backbone.pretrained=false \
    trainer="$TRAINER" trainer.max_steps="$SMOKE_STEPS" trainer.val_check_interval="$SMOKE_STEPS" \
    +trainer.limit_val_batches=2 trainer.enable_progress_bar=false data.augment_on=device data.batch_size="$BATCH" \
    data.jitter_views=independent budget.stopping=none \
    data.num_workers="$SMOKE_WORKERS" data.test_pairs_per_image=1 +data.scene.train_scenes=$((4 * BATCH)) \
    +data.scene.val_scenes=8 +data.scene.test_scenes=8 "${tiny[@]}" logger=tensorboard sweep_name=smoke
}
part_report() {
  local grids=()
  # shellcheck disable=SC2206  # GRIDS: experiment names, split on spaces
  [[ -n $GRIDS ]] && grids=(--grids $GRIDS)
  # the paper's grids under both protocols (their budgets differ ~85x); the dry run's mini_study has one
  ((DRY)) || grids+=(--variant protocol=authors --variant protocol=ours)
  "$PY" benchmarks/gpu_report.py "$OUT_DIR" --work "$WORK" --write "${grids[@]}"
}
export -f part_env part_table part_loaders part_compile part_smoke part_report

now() { date +%s.%N; }
START=$(now)
FAILED=()
run_part() {  # run_part NAME: part_NAME under its budget, cut to what is left before the deadline
  local name=$1 budget=${BUDGET[$1]} reserve=0 t0 rc status elapsed cpu=0 left
  [[ $name != report ]] && reserve=${BUDGET[report]}
  left=$(awk -v s="$START" -v n="$(now)" -v d="$DEADLINE" -v r="$reserve" 'BEGIN { printf "%d", d - (n - s) - r }')
  ((budget > left)) && budget=$left
  if ((budget < 5)); then
    status=skipped rc=-1 elapsed=0
    echo "== $name: skipped, ${left} s left before the ${DEADLINE} s deadline"
  else
    echo "== $name (budget $budget s)"
    t0=$(now)
    # timeout runs the part in its own process group and stops all of it (loader workers, compile workers).
    cpu=$( { TIMEFORMAT='%U %S'; time timeout --kill-after=10 "$budget" bash -c "part_$name" 1>&3 2>&4; } 2>&1 )
    rc=$?
    elapsed=$(awk -v a="$t0" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }')
    cpu=$(awk -v c="$cpu" 'BEGIN { split(c, x, " "); printf "%.1f", x[1] + x[2] }')
    case $rc in
      0) status=ok ;;
      124|137) status="timed out" ;;
      *) status=failed ;;
    esac
    echo "== $name: $status after $elapsed s, $cpu s of CPU (budget $budget s, exit $rc)"
  fi
  printf '%s\t%s\t%s\t%s\t%s\t%s\n' "$name" "$status" "$elapsed" "$cpu" "$budget" "$rc" >>"$WORK/parts.tsv"
  [[ $status == ok ]] || FAILED+=("$name: $status")
}

echo "gpu_check: $( ((DRY)) && echo 'dry run on the CPU' || echo "$DEVICE") with $PY, $NCPU cores, into $OUT_DIR"
run_part env
if [[ ${FAILED[*]-} == env* ]]; then
  echo "the environment is not usable: nothing else runs" >&2
else
  for part in table loaders compile smoke; do
    [[ -z $ONLY || ,$ONLY, == *,$part,* ]] && run_part "$part"
  done
fi
run_part report
total=$(awk -v s="$START" -v n="$(now)" 'BEGIN { printf "%.1f", n - s }')
echo "== parts (elapsed, CPU, budget, s):"
awk -F'\t' '{ printf "   %-8s %-10s %7s %7s %5s\n", $1, $2, $3, $4, $5 }' "$WORK/parts.tsv"
echo "== total $total s"

# What comes back from a lent machine: at most 8 files, plain names, at most 2 folders down.
mapfile -t files < <(cd "$OUT_DIR" && find . -type f | sed 's|^\./||' | sort)
((${#files[@]} <= 8)) || FAILED+=("$OUT_DIR holds ${#files[@]} files; at most 8 come back")
for f in "${files[@]}"; do
  [[ $f =~ ^[A-Za-z0-9._-]+(/[A-Za-z0-9._-]+){0,2}$ ]] || FAILED+=("output file '$f': not a name that comes back")
done
if ((${#FAILED[@]})); then
  printf 'gpu_check FAILED: %s\n' "${FAILED[@]}" >&2
  exit 1
fi
echo "gpu_check passed: ${files[*]}"
