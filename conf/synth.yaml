# effgrasp-synth: synthetic pybullet scenes in the Jacquard on-disk format.
#   effgrasp-synth out=DIR scenes=N res=300 seed=S objects=train|test
#   effgrasp-synth randomize=true ...   (domain randomisation, see effgrasp/synth/randomize.py; also writes
#                                         0_<id>_stereo_depth.tiff, the noisy sensor depth, holes = 0)
# Writes DIR/<id>/{0_<id>_RGB.png, 0_<id>_perfect_depth.tiff, 0_<id>_mask.png, 0_<id>_grasps.txt, scene.json}
# and DIR/manifest.json (every setting, the generator's version and a content hash of the scenes: two copies of a
# set hold the same scenes when their "content"."sha256" agree). A DIR that holds the same set is reused; one
# that holds another set (or scenes without a manifest) is refused unless regenerate=true, which removes them.
defaults:
  - paths: default
  # log to the terminal only: no synth.log in the working directory
  - override hydra/job_logging: stdout
  - _self_

# Where data=synthetic reads (data.root = .../synthetic/train, data.test_root = .../synthetic/test).
out: ${paths.data_dir}/synthetic/${objects}
scenes: 100
res: 300
seed: 0
# random_urdfs family: test = object ids with id % 5 == 0, train = the others (never shared).
objects: train
objects_per_scene: 1
# urdf (random_urdfs objects) | bar (thin boxes lying flat) | box | mixed (random_urdfs with flat rods, cylinders, slabs)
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
# true: replace the scenes of another set in `out` (never done without it).
regenerate: false
# Domain randomisation: off keeps the fixed top-down camera above (the same bytes as before it existed).
# On, every scene draws camera (scale, FOV, tilt 0-50°, principal point), table (height, tilt, finite with floor and background), objects (count,
# size, clutter), lighting/colours/textures and a depth-sensor model from the ranges below (each [low, high];
# fields of effgrasp.synth.randomize.Randomization, whose docstring gives the units), and stores every drawn value
# in scene.json under "randomization". Sizes in pixels are at res=300 and scale with res.
randomize: false
randomization:
  px_per_m: [200.0, 1700.0]
  fov_deg: [40.0, 70.0]
  tilt_deg: [0.0, 50.0]
  principal_px: [-6.0, 6.0]
  table_height: [-0.05, 0.05]
  table_tilt_deg: [0.0, 2.0]
  table_finite: 0.7          # probability of a finite table (edges, floor, background) instead of the endless plane
  table_size: [0.3, 1.4]
  floor_drop: [0.3, 1.5]
  wall: 0.7                 # probability of a wall beyond the far edge
  wall_gap: [0.0, 0.4]
  floor_clutter: [0, 4]
  objects: [1, 2]
  extent: [0.03, 0.15]
  distractors: [0, 3]
  distractor_size: [0.01, 0.04]
  noise_sigma0: [0.0005, 0.0015]
  noise_sigma2: [0.0005, 0.0025]
  quant_step2: [0.0005, 0.002]
  edge_drop: [0.5, 1.0]
  edge_dilate_px: [0, 2]
  holes: [0, 20]
  hole_radius_px: [1.0, 4.0]
  kinect: 0.4               # probability of the structured-light (Kinect v1) sensor instead of the stereo one
  clean_sensor: 0.25        # probability of no sensor model (the sensor file holds the perfect depth)
  kinect_noise_scale: [0.7, 1.5]
  flying: [0.2, 0.8]
  range_depth: 0.4          # probability that the sensor depth is written as Euclidean range, not z
  # object families (shares of all objects, the rest random_urdfs; set from the shared Cornell images' height
  # bands, docs/data.md): standing boxes, things under 1.6 cm, long objects grasped in the middle; sizes in metres
  tall_box: 0.22
  thin: 0.3
  long_middle: 0.33
  tall_height: [0.07, 0.20]
  thin_length: [0.06, 0.18]
  long_length: [0.12, 0.25]
  # appearance (effgrasp/synth/appearance.py): colours and textures (probabilities), per-object looks
  table_rgb: [0.2, 0.95]
  table_neutral: 0.5        # probability of a grey / white / beige table (one level, ±0.04 tint)
  table_texture: 0.5
  background_texture: 0.7   # probability of a texture on the floor and on each background box
  object_texture: 0.6
  dark_object: 0.15
  shiny_object: 0.25        # white highlights of strength `specular` (0-1) and Phong exponent `shininess`
  specular: [0.3, 0.9]
  shininess: [8.0, 60.0]
  # lighting (degrees above the table, any azimuth; TinyRenderer's coefficients) and cast shadows (probability)
  light_elevation_deg: [20.0, 90.0]
  light_intensity: [0.3, 1.0]
  ambient: [0.2, 0.7]
  light_specular: [0.0, 0.5]
  shadow: 0.7
  # camera: gain per channel, exposure (gain before the gamma, clipped), gamma, defocus blur (probability,
  # σ in px at res=300), noise (σ, 0-255)
  white_balance: [0.85, 1.15]
  exposure: [0.6, 1.6]
  gamma: [0.8, 1.25]
  blur: 0.5
  blur_px: [0.3, 1.5]
  rgb_noise: [0.0, 4.0]
# Parallel-jaw gripper of the scenes and trials (metres, degrees); see effgrasp.synth.scene_gripper.SceneGripper.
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
