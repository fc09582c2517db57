# Sourced by tools/reproduce.sh and tools/train_photo_weights.sh: train one network into a run folder once.
#
#   train_once LABEL DIR COMMIT COMMAND...
#
# When DIR/DONE exists the network was trained by an earlier call: says so and returns. Otherwise
# empties DIR, runs COMMAND (a `python -m ems_lightning train ... hydra.run.dir=DIR`, possibly wrapped),
# copies the newest DIR/checkpoints/best-*.ckpt to DIR/checkpoints/best.ckpt and writes COMMIT to
# DIR/DONE (tools/export_weights.py reads it as the commit that trained the network), each by a rename.
train_once() {
  local label=$1 dir=$2 commit=$3
  shift 3
  if [[ -f "$dir/DONE" ]]; then
    echo "== $label: done earlier ($dir/DONE), not retrained"
    return
  fi
  rm -rf "$dir"
  "$@"
  # copy, then rename: a run killed mid-copy leaves no truncated best.ckpt, and DONE only after it
  cp "$(ls "$dir"/checkpoints/best-*.ckpt | tail -n 1)" "$dir/checkpoints/best.ckpt.tmp"
  mv -f "$dir/checkpoints/best.ckpt.tmp" "$dir/checkpoints/best.ckpt"
  echo "$commit" > "$dir/DONE.tmp"
  mv -f "$dir/DONE.tmp" "$dir/DONE"
}
