# The val-selected checkpoint and last.ckpt, rewritten after every epoch.
# Selection monitors val/select = val/acc with ties broken by lower val/loss (effgrasp.module.selection_score):
# a small val set that saturates at val/acc = 1.0 keeps improving the checkpoint through its loss instead of
# freezing on the first perfect epoch.
# last.ckpt has its own unmonitored ModelCheckpoint: Lightning 2.6's `save_last` on a monitored
# checkpoint rewrites it only in epochs where val/acc improved, so `ckpt_path=last` would lose the
# epochs since (tests/test_faults.py kills a run and checks the resumed one equals an uninterrupted one).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}-val_acc{val/acc:.4f}"
  auto_insert_metric_name: false
  monitor: val/select
  mode: max
  save_top_k: 1
  save_last: false
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
progress_bar:
  _target_: lightning.pytorch.callbacks.TQDMProgressBar
  refresh_rate: 10
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
