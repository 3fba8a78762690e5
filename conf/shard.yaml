# effgrasp-shard: write a dataset once, at the training scale, as litdata shards (effgrasp/data/shards.py), then
# train, evaluate and sweep from them with data.shards=DIR (no source file is listed or read again).
#   effgrasp-shard data=jacquard data.root=PATH out=DIR            (data=cornell | synthetic alike)
#   effgrasp-train data=jacquard data.shards=DIR trainer=gpu ...
# The canvases depend on the data config's reader settings (output_size, crop, crop_size, the depth file):
# shard with the ones you train with; a training run whose settings differ is a one-line error.
# Writes DIR/root/ (data.root), DIR/test_root/ (data.test_root, when set) and DIR/effgrasp_shards.json.
# Run it again on the same DIR to finish an interrupted build (on any host: it goes on with the num_workers and
# chunk_bytes it started with, recorded in effgrasp_shards.json); other settings or sources are refused.
defaults:
  - data: cornell
  - paths: default
  - override hydra/job_logging: stdout
  - _self_

task_name: shard
seed: 0
out: ???
# litdata worker processes: null = every core this process may use (os.sched_getaffinity); a resumed build
# keeps the recorded number (litdata's checkpoints are per worker)
num_workers: null
# bytes per chunk file (litdata): what an object store serves per request and the loader shuffles within;
# recorded, and kept by a resumed build
chunk_bytes: 32MB
progress: true

# Run in place: no outputs/ folder, no .hydra/ copy of the config.
hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
