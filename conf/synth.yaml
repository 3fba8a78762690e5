# effgrasp-synth: synthetic pybullet scenes in the Jacquard on-disk format.
#   effgrasp-synth out=DIR scenes=N res=300 seed=S objects=train|test
# Writes DIR/<id>/{0_<id>_RGB.png, 0_<id>_perfect_depth.tiff, 0_<id>_mask.png, 0_<id>_grasps.txt, scene.json}.
defaults:
  # log to the terminal only: no synth.log in the working directory
  - override hydra/job_logging: stdout
  - _self_

out: data/synth/${objects}
scenes: 100
res: 300
seed: 0
# random_urdfs family: test = object ids with id % 5 == 0, train = the others (never shared).
objects: train
objects_per_scene: 1
# urdf (random_urdfs objects) | bar (thin boxes lying flat) | box
shape: urdf
# tiny (TinyRenderer, CPU) | egl (pybullet's EGL plugin; falls back to tiny with a warning)
renderer: tiny
# true: keep only the analytic positives that also succeed in a simulated grasp trial (slow).
validate: false
# Candidates per scene: n_centres random object cells x n_angles angles; at most max_grasps written.
n_centres: 64
n_angles: 12
max_grasps: 300
max_attempts: 20
# Top-down camera: view_width metres of the plane seen from camera_height metres (750 px/m at res=300).
camera_height: 0.6
view_width: 0.4
progress: true
# Parallel-jaw gripper (metres, degrees); see effgrasp.pybullet_scene.Gripper.
gripper:
  max_opening: 0.085
  finger_thickness: 0.01
  finger_length: 0.05
  finger_depth: 0.02
  min_height: 0.004
  clearance: 0.005
  jaw_widths: [0.01, 0.02, 0.03]
  friction_deg: 30.0
  close_force: 40.0

# Run in place: no outputs/ folder, no .hydra/ copy of the config.
hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
