#!/usr/bin/env bash
# docs/own_category.md at its small size: toy kettle meshes -> dataset -> voxel generator -> DAgger -> test reports.
# Usage: examples/own_category/walkthrough.sh WORK_DIR   (prints "TIME <step> <seconds>" after each step)
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
WORK="${1:?give a work folder}"
mkdir -p "$WORK" && cd "$WORK"
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
step() { local name=$1; shift; local t0; t0=$(date +%s.%N); "$@"; printf 'TIME %s %.1f s\n' "$name" "$(echo "$(date +%s.%N) - $t0" | bc)"; }
COMMON=(--meshes kettle_meshes --category kettle --up +z --size 64 --split 0.75,0.125,0.125 --elevation 0,60 --quiet)
step meshes python "$HERE/make_meshes.py" --out kettle_meshes --count 16
step grid navpose data grid --meshes kettle_meshes --up +z --out kettle_grid.png
step synth_gen navpose data synth "${COMMON[@]}" --views 48 --out kettle_gen
step synth_nav navpose data synth "${COMMON[@]}" --views 20 --purpose navigation --out kettle_nav
step voxel_train navpose-voxel-train fit --data.root kettle_gen --seed_everything 0 --trainer.max_steps 300 \
    --trainer.limit_val_batches 2 --trainer.check_val_every_n_epoch 5 --trainer.default_root_dir vrun \
    --trainer.enable_progress_bar false --model.export_path kettle.pt
export NAVPOSE_GENERATOR_PATH="$PWD"   # --generator.checkpoint kettle finds ./kettle.pt
step fit_dagger navpose fit --generator voxel --generator.checkpoint kettle --policy dagger \
    --policy.samples_per_round 512 --trainer.max_epochs 4 --data.num_val_targets 32 \
    --trainer.enable_progress_bar false --trainer.default_root_dir runs
RUN=runs/lightning_logs/version_0
CKPT=$(ls "$RUN"/checkpoints/*.ckpt | tail -1)
TEST=(--data.root kettle_nav --data.image_size 32 --trainer.enable_progress_bar false)
step test_dagger navpose test --config "$RUN/config.yaml" --ckpt_path "$CKPT" "${TEST[@]}" --policy.report_dir report_dagger
step test_hybrid navpose test --config "$RUN/config.yaml" --ckpt_path "$CKPT" --policy dagger+gd "${TEST[@]}" \
    --policy.report_dir report_hybrid
step test_gd navpose test --generator voxel --generator.checkpoint kettle --policy gd "${TEST[@]}" \
    --policy.report_dir report_gd
