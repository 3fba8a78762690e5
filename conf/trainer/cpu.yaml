_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
max_epochs: 50
# This hardware's default: bf16-mixed where the CPU has bf16 matrix instructions (AVX512-BF16 / AMX), else
# 32-true (effgrasp/precision.py). trainer.precision=32 (or any Lightning precision) overrides it.
precision: ${precision:cpu}
deterministic: true
log_every_n_steps: 10
check_val_every_n_epoch: 1
default_root_dir: ${paths.output_dir}
enable_progress_bar: true
enable_model_summary: true
