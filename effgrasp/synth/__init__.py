"""Synthetic grasping scenes rendered with pybullet, written in the Jacquard on-disk format.

``effgrasp-synth out=DIR scenes=N res=300 seed=S objects=train|test`` (Hydra, ``conf/synth.yaml``) calls
:func:`effgrasp.synth.generate.ensure_scenes`, whose :func:`effgrasp.synth.generate.generate_scenes` writes one
folder per scene::

    DIR/<id>/0_<id>_RGB.png             (res, res, 3) uint8
    DIR/<id>/0_<id>_perfect_depth.tiff  (res, res) float32 metres, z-distance from the camera, zlib-compressed
    DIR/<id>/0_<id>_mask.png            (res, res) uint8, 255 on the objects, 0 elsewhere
    DIR/<id>/0_<id>_grasps.txt          one positive grasp a line, ``x;y;theta;w;h`` (Jacquard's format)
    DIR/<id>/0_<id>_stereo_depth.tiff   (randomize only) (res, res) float32 metres, the simulated sensor's
                                        depth: noise, quantisation, holes (0) at discontinuities and at random
    DIR/<id>/scene.json                 objects (URDF path relative to ``pybullet_data.getDataPath()`` or box
                                        size, scale, settled pose), camera, gripper and physics: enough to replay
                                        (randomize: also ``table`` and every drawn value under ``randomization``)
    DIR/manifest.json                   every setting, the generator's version (``generate.GENERATOR``), the content
                                        hash of each scene and of the set, and where it was made: the record
                                        by which a folder is reused, and two copies of a set compared

The same settings give the same bytes on every x86-64 host: the generator does its products and
transcendental functions in a fixed, CPU-independent way (:func:`effgrasp.synth.arithmetic.matmul`; numpy's BLAS
and AVX-512 loops rounded differently per CPU).  A folder holding another set is never emptied without
``regenerate=true``.

Scene ids are ``f"{prefix}{seed:04d}_{index:05d}"`` with prefix ``train``/``test`` (or the primitive's name).

Scenes: ``objects_per_scene`` objects from ``pybullet_data/random_urdfs`` (or box primitives) are dropped on
a plane and simulated until at rest; a top-down camera (:class:`effgrasp.synth.world.Camera`: image up =
world +y) renders RGB, depth (from the z-buffer) and the segmentation mask.  Object families: object id
``k`` (``random_urdfs/kkk``) belongs to ``test`` when ``k % 5 == 0`` and to ``train`` otherwise; an object
that fails to load, falls out of view or yields no grasp is skipped (the scene is redrawn).

Domain randomisation (``randomize=True``, :mod:`effgrasp.synth.randomize`): each attempt draws the camera
(scale, FOV, tilt 0-50° off the table normal at any azimuth, principal point), the table (height, tilt ≤ 2°;
by default 70 % of scenes a finite table whose edges may be in view, with the floor 0.3-1.5 m below, in 70 % of
those a wall beyond the far edge, and boxes on the floor), 1-2 objects kept apart plus flat distractor plates,
table colour / texture, lighting and the camera's colour response, and a depth sensor (none, stereo or
structured-light; z or Euclidean range;
:mod:`effgrasp.synth.sensors`), written beside the perfect depth.  Labels stay exact under tilt: the height map
is built in the table's frame from 3-D back-projected pixels (floor and background read 0) and the grasps are
projected back through the camera (:func:`effgrasp.synth.labels.label_grid`,
:func:`effgrasp.synth.labels.ortho_to_image`); surfaces hidden from the camera read as the lowest visible
neighbour.  Off, the output is byte-identical to the fixed top-down generator.

Randomised scenes also draw their looks (:mod:`~effgrasp.synth.appearance`: procedural textures on objects,
tables, floors and walls, dark and shiny objects, light direction and cast shadows; exposure, blur and noise in
:func:`effgrasp.synth.sensors.camera_rgb`) and their objects from the families real tables hold
(:mod:`~effgrasp.synth.families`: tall boxes, thin things under 1.6 cm, long objects graspable in the middle,
beside the random_urdfs meshes), with the shares of :class:`effgrasp.synth.randomize.Randomization`.

Modules: :mod:`~effgrasp.synth.world` (pybullet world, camera, table), :mod:`~effgrasp.synth.scene_gripper`
(the scenes' gripper), :mod:`~effgrasp.synth.objects` (object records, the mix, settling),
:mod:`~effgrasp.synth.families` and :mod:`~effgrasp.synth.appearance` (above), :mod:`~effgrasp.synth.labels`
(height map, analytic check, projections), :mod:`~effgrasp.synth.grasp_files` (Jacquard's grasp text),
:mod:`~effgrasp.synth.randomize` (ranges and draws), :mod:`~effgrasp.synth.sensors` (depth sensors, colour
response), :mod:`~effgrasp.synth.arithmetic` (host-independent arithmetic), :mod:`~effgrasp.synth.generate`
(scenes), :mod:`~effgrasp.synth.trials` (simulated grasp trials), :mod:`~effgrasp.synth.cli` (``effgrasp-synth``).

Labels (:func:`effgrasp.synth.labels.label_grasps`): antipodal candidates (random centres on the objects × ``n_angles`` angles)
are checked analytically on the orthographic height map (:func:`effgrasp.synth.labels.orthographic_height_map`)
for a parallel-jaw gripper (:class:`effgrasp.synth.scene_gripper.SceneGripper`): the fingertips descend to ``finger_depth`` below the
surface at the grasp centre (not below ``min_height``), both finger footprints must be free down there, the
palm must clear the object, and the two contacts must be antipodal within the friction cone
(:func:`effgrasp.synth.labels.analytic_check`).  Each accepted grasp is written once per accepted jaw width.

Theta convention of ``grasps.txt`` (pinned on the real Jacquard files in ``../shared/data/jacquard``): theta
is in degrees measured from the image x-axis toward image *down* (clockwise as seen), i.e.
``theta_deg = -degrees(angle)`` for an effgrasp angle; ``w`` is the opening and ``h`` the jaw.  On the real
files this reading puts both finger positions (0.6 w from the centre) off the object mask for 90 % of the
grasps, against 73 % for the opposite sign (and 30-39 % when ``h`` is taken as the opening).
"""
