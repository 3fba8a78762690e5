# Jacquard dataset as distributed: <scene>/<n>_<scene>_{RGB.png,perfect_depth.tiff,stereo_depth.tiff,mask.png,grasps.txt}.
# The paper trains Jacquard without augmentation.
_target_: effgrasp.data.datamodule.GraspDataModule
dataset:
  _target_: effgrasp.data.jacquard.JacquardDataset
  _partial_: true
  depth: perfect
root: ${paths.data_dir}/jacquard
modality: rgbd
output_size: 300
split: object
n_folds: 5
fold: 0
val_fraction: 0.1
seed: ${seed}
batch_size: 8
# DataLoader workers: from the machine and the trainer (effgrasp/workers.py: none on a CPU of <= 4 cores,
# up to 8 per GPU); persistent across epochs; any number overrides it
num_workers: ${workers:${oc.select:trainer.accelerator,cpu},${oc.select:trainer.devices,1}}
photometric: true  # with augment: rgb brightness/contrast/hue, depth noise and holes
depth_norm: mean  # depth channel: mean = clip(d - mean(d), ±1) (GG-CNN, the paper); table = relative to the fitted table (view-robust); table_bg = table, walls and stacks beyond it read as background
mix_root: null  # synthetic scenes mixed into the train batches (effgrasp/data/mixing.py), e.g. data/synthetic-randomized/train
mix_fraction: 0.5  # their share of each training epoch
mix_depth: stereo  # which depth file of the scenes is read
augment: false
cache: memory
cache_dir: null
# memory cache budget per loader process, GB (output-scale arrays only); null: half the available memory,
# split between the loader processes; beyond it samples are computed every time (one logged line)
cache_max_gb: null
# a folder of effgrasp-shard (litdata shards at the training scale) to stream instead of reading root: the way to
# train on the full datasets (docs/data.md); null reads the files
shards: null
# pin batches for the GPU: null = when the trainer runs on CUDA
pin_memory: null
