#!/usr/bin/env bash
# Reproduce every table of the paper end to end: train RootFinder, OriPredictor, then FiberEnder
# (its encoder initialised from the OriPredictor checkpoint, trained on pseudo-labels grown by it)
# and its two ablated variants, run the four table sweeps and write the results markdown.
#
#   tools/reproduce.sh cpu  [OUT]   # CPU default sizes on 2 cores -> docs/results.md and weights/
#   tools/reproduce.sh paper [OUT]  # the paper's sizes and schedules, for one GPU -> docs/results_paper.md
#   tools/reproduce.sh smoke [OUT]  # a few batches and views of everything (checks the script) -> OUT/results.md
#
# OUT (default outputs/reproduce/<preset>) holds the training runs (OUT/train/<network>), the table
# sweeps (OUT/tables/<preset>/<table>/<row>) and timings. Re-running resumes: a network whose run
# finished (OUT/train/<network>/DONE) is not retrained, and a table row with a metrics.json of the same
# config is not recomputed. Extra arguments after OUT are passed to every train and evaluate call
# (e.g. data.root=PATH for an EBStore-format dataset on disk).
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ "${1:-}" == -h || "${1:-}" == --help ]]; then  # the header above is the usage
  sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
  exit 0
fi
PRESET=${1:-cpu}
OUT=${2:-outputs/reproduce/$PRESET}
shift $(( $# > 2 ? 2 : $# ))
EXTRA=("$@")
DATA_EXTRA=()  # the data.* overrides also go to the dataset stage
for arg in ${EXTRA[@]+"${EXTRA[@]}"}; do if [[ "$arg" == data.* ]]; then DATA_EXTRA+=("$arg"); fi; done
if [[ -x .venv/bin/python && -z "${PYTHON:-}" ]]; then PYTHON=.venv/bin/python; fi
PYTHON=${PYTHON:-python}
EMS=("$PYTHON" -m ems_lightning)

case "$PRESET" in
  cpu)
    COMMON=(data=synth trainer=cpu)
    EVAL=()
    RF=(module=rootfinder trainer.max_epochs=10)
    ORI=(module=oripredictor trainer.max_epochs=12)
    FE_EPOCHS=8  # the full FiberEnder's val/mle_best was still falling at epoch 6 of 6 (9 would pass 90 min)
    FE_SUFFIX=""
    RESULTS=docs/results.md
    ;;
  paper)
    COMMON=(data=synth_paper trainer=gpu)
    EVAL=(device=cuda)  # the paper-size networks also evaluate on the GPU
    RF=(experiment=paper_rootfinder)      # conf/experiment/paper_*.yaml: the paper's training recipes
    ORI=(experiment=paper_oripredictor)
    FE_EXPERIMENT=(experiment=paper_fiberender)
    FE_EPOCHS=100
    FE_SUFFIX="_paper"
    RESULTS=docs/results_paper.md
    ;;
  smoke)
    COMMON=(data=synth trainer=cpu)
    TRAIN_LIMITS=(trainer.limit_train_batches=2 trainer.limit_val_batches=1 trainer.max_epochs=1)
    EVAL=(max_views=1 render_views=1)
    RF=(module=rootfinder "${TRAIN_LIMITS[@]}")
    ORI=(module=oripredictor "${TRAIN_LIMITS[@]}")
    FE_EPOCHS=1
    FE_SUFFIX=""
    FE_LIMITS=(trainer.limit_train_batches=2 trainer.limit_val_batches=1)
    RESULTS=$OUT/results.md
    ;;
  *)
    echo "reproduce.sh: error: preset must be cpu, paper or smoke, got '$PRESET'" >&2
    exit 2
    ;;
esac

mkdir -p "$OUT"
TIMINGS="$OUT/timings.tsv"
: > "$TIMINGS.new"
[[ -f "$TIMINGS" ]] && cp "$TIMINGS" "$TIMINGS.new"

COMMIT="$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)$(git diff --quiet HEAD 2>/dev/null || echo '+dirty')"

stage() {  # stage NAME COMMAND... : run it; record its wall time (seconds) and the commit it ran at
  local name=$1; shift
  local start=$SECONDS
  echo "== $name: $*"
  "$@"
  local took=$(( SECONDS - start ))
  # a stage run again replaces its line in place, so the table keeps the pipeline's order
  awk -F'\t' -v OFS='\t' -v n="$name" -v t="$took" -v c="$COMMIT" \
    '$1 == n { print n, t, c; done = 1; next } { print } END { if (!done) print n, t, c }' \
    "$TIMINGS.new" > "$TIMINGS.tmp"
  mv "$TIMINGS.tmp" "$TIMINGS.new"
  cp "$TIMINGS.new" "$TIMINGS.tmp" && mv -f "$TIMINGS.tmp" "$TIMINGS"
  echo "== $name: ${took} s"
}

source tools/train_once.sh
train() {  # train NAME OVERRIDES... : one network into OUT/train/NAME (timed), skipped when already DONE
  local name=$1; shift
  local dir="$OUT/train/$name"
  train_once "train_$name" "$dir" "$COMMIT" stage "train_$name" "${EMS[@]}" train "${COMMON[@]}" "$@" \
    hydra.run.dir="$dir" trainer.enable_progress_bar=false ${EXTRA[@]+"${EXTRA[@]}"}
}

stage dataset "${EMS[@]}" synth "${COMMON[0]}" ${DATA_EXTRA[@]+"${DATA_EXTRA[@]}"}
train rootfinder "${RF[@]}"
train oripredictor "${ORI[@]}"
ORI_CKPT="$OUT/train/oripredictor/checkpoints/best.ckpt"
FE_RECIPE=(${FE_EXPERIMENT[@]+"${FE_EXPERIMENT[@]}"} trainer.max_epochs=$FE_EPOCHS ${FE_LIMITS[@]+"${FE_LIMITS[@]}"} module.params.labels=pseudo
           module.params.pseudo_oripredictor="$ORI_CKPT" module.params.init_from="$ORI_CKPT")
train fiberender module=fiberender$FE_SUFFIX "${FE_RECIPE[@]}"
train fiberender_nope module=fiberender_nope$FE_SUFFIX "${FE_RECIPE[@]}"
train fiberender_norecurrent module=fiberender_norecurrent$FE_SUFFIX "${FE_RECIPE[@]}"

CKPT=(ckpt.rootfinder="$OUT/train/rootfinder/checkpoints/best.ckpt"
      ckpt.oripredictor="$ORI_CKPT"
      ckpt.fiberender="$OUT/train/fiberender/checkpoints/best.ckpt"
      ckpt.fiberender_nope="$OUT/train/fiberender_nope/checkpoints/best.ckpt"
      ckpt.fiberender_norecurrent="$OUT/train/fiberender_norecurrent/checkpoints/best.ckpt")
for table in roots length comparison ablation; do
  stage "table_$table" "${EMS[@]}" evaluate -m experiment=table_$table "${CKPT[@]}" \
    "${COMMON[0]}" paths.log_dir="$OUT" tables_name="$PRESET" ${EVAL[@]+"${EVAL[@]}"} ${EXTRA[@]+"${EXTRA[@]}"}
done

# provenance: the exact command, the commit, the machine and the wall time of every stage
HEADER="$OUT/header.md"
{
  echo "# Reproduction results: preset \`$PRESET\`"
  echo
  # the commit this invocation started at (HEAD may move while it runs); each stage row has its own
  echo "Made by \`tools/reproduce.sh $PRESET $OUT${EXTRA[*]:+ ${EXTRA[*]}}\` started at commit" \
       "\`$COMMIT\` on $(date -u +%Y-%m-%d). The script resumes: each stage below ran at the commit in its row."
  echo "Machine: $(nproc --all) CPU cores ($(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2 | xargs || uname -m))," \
       "torch $("$PYTHON" -c 'import torch; print(torch.__version__)')," \
       "GPU: $("$PYTHON" -c 'import torch; print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none")')."
  echo
  echo "| stage | wall time | commit |"
  echo "|---|---|---|"
  total=0
  while IFS=$'\t' read -r name secs commit; do
    total=$(( total + secs ))
    printf '| %s | %dm %02ds | `%s` |\n' "$name" $(( secs / 60 )) $(( secs % 60 )) "${commit:-unknown}"
  done < "$TIMINGS"
  printf '| **total** | **%dm %02ds** | |\n' $(( total / 60 )) $(( total % 60 ))
  echo
  echo "Checkpoints (SHA-256):"
  echo
  for name in rootfinder oripredictor fiberender fiberender_nope fiberender_norecurrent; do
    f="$OUT/train/$name/checkpoints/best.ckpt"
    echo "- $name: \`$(sha256sum "$f" | cut -c1-16)…\` ($(basename "$(ls "$OUT/train/$name"/checkpoints/best-*.ckpt | tail -n 1)"))"
  done
  echo
} > "$HEADER.tmp"
mv -f "$HEADER.tmp" "$HEADER"  # tools/export_weights.py reads it: never a half-written one
FOOTER=()  # hand-written notes on the orderings that fail, appended when present
if [[ -f "docs/results_${PRESET}_notes.md" ]]; then FOOTER=(footer="docs/results_${PRESET}_notes.md"); fi
"${EMS[@]}" tables dir="$OUT/tables/$PRESET" header="$HEADER" out="$RESULTS" overwrite=true ${FOOTER[@]+"${FOOTER[@]}"}
rm -f "$TIMINGS.new"
if [[ "$PRESET" == cpu ]]; then  # the default weights of `reconstruct` (weights/, with their manifest)
  "$PYTHON" tools/export_weights.py "$OUT" --to weights
fi
