#!/usr/bin/env bash
# Train the two networks `reconstruct` uses beyond the reproduction's, on Gabor orientation maps of the
# synthetic photos (experiment=gabor_orientation, the real-photo path's input), and optionally add them to
# the bundled weights:
#   1. oripredictor_photo: the OriPredictor recipe of `tools/reproduce.sh cpu` (12 epochs);
#   2. fiberender_photo: the FiberEnder recipe (8 epochs), its encoder initialised from and its
#      pseudo-labels grown by the OriPredictor of step 1.
#
#   tools/train_photo_weights.sh [OUT] [OVERRIDE ...]       # trains into OUT/train/<name> (default outputs/photo_weights)
#   EXPORT_TO=weights tools/train_photo_weights.sh [OUT]    # ... then tools/export_weights.py --add NAME=best.ckpt
#
# Re-running resumes: a network whose run finished (OUT/train/<name>/DONE) is not retrained. OVERRIDEs
# go to both train calls after the recipe (e.g. trainer.max_epochs=1 trainer.limit_train_batches=2 for a
# quick check). Each exported manifest entry records the train command and the commit it ran at.
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ "${1:-}" == -h || "${1:-}" == --help ]]; then  # the header above is the usage
  sed -n '2,/^set -euo/p' "$0" | sed '$d' | sed 's/^# \{0,1\}//'
  exit 0
fi
OUT=${1:-outputs/photo_weights}
shift $(( $# > 1 ? 1 : $# ))
EXTRA=("$@")
if [[ -x .venv/bin/python && -z "${PYTHON:-}" ]]; then PYTHON=.venv/bin/python; fi
PYTHON=${PYTHON:-python}
COMMIT="$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)$(git diff --quiet HEAD 2>/dev/null || echo '+dirty')"
COMMON=(data=synth trainer=cpu experiment=gabor_orientation)

source tools/train_once.sh
run_train() {  # run_train DIR OVERRIDES... : the train call, its command line kept in DIR/COMMAND for the export
  local dir=$1; shift
  echo "== $(basename "$dir"): train ${COMMON[*]} $*"
  "$PYTHON" -m ems_lightning train "${COMMON[@]}" "$@" ${EXTRA[@]+"${EXTRA[@]}"} hydra.run.dir="$dir" \
    trainer.enable_progress_bar=false
  echo "python -m ems_lightning train ${COMMON[*]} $* ${EXTRA[*]+${EXTRA[*]}}" > "$dir/COMMAND"
}
train() {  # train NAME OVERRIDES... : one network into OUT/train/NAME, skipped when already DONE
  local dir="$OUT/train/$1"; shift
  train_once "$(basename "$dir")" "$dir" "$COMMIT" run_train "$dir" "$@"
}

ORI="$OUT/train/oripredictor_photo/checkpoints/best.ckpt"
train oripredictor_photo module=oripredictor trainer.max_epochs=12
train fiberender_photo module=fiberender trainer.max_epochs=8 module.params.labels=pseudo \
  module.params.pseudo_oripredictor="$ORI" module.params.init_from="$ORI"

if [[ -n "${EXPORT_TO:-}" ]]; then
  for name in oripredictor_photo fiberender_photo; do
    dir="$OUT/train/$name"
    "$PYTHON" tools/export_weights.py --to "$EXPORT_TO" --add "$name=$dir/checkpoints/best.ckpt" \
      --command "$(cat "$dir/COMMAND")" --commit "$(cat "$dir/DONE")"
  done
fi
