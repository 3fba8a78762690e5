# Offline unless the user sets WANDB_MODE (e.g. WANDB_MODE=online).
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  project: effgrasp
  name: ${task_name}
  mode: ${oc.env:WANDB_MODE,offline}
