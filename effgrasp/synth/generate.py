"""Scene generation: one scene rendered, labelled and written (:func:`write_scene`), a folder of scenes
(:func:`generate_scenes`), the camera and object records of a randomised scene (:func:`randomized_camera`,
:func:`randomized_records`), and a folder kept as one described set (:func:`ensure_scenes`: its
``manifest.json`` of :func:`generation_manifest` settings, :data:`GENERATOR` and :func:`content_hash`)."""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import math
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet
import tifffile

from effgrasp.synth.appearance import dress, highlights, texture_bank
from effgrasp.synth.grasp_files import jacquard_lines
from effgrasp.synth.labels import label_grasps, orthographic_height_map
from effgrasp.synth.objects import object_family, object_mix, record_extent, sample_object_records, settle
from effgrasp.synth.randomize import Randomization, draw
from effgrasp.synth.scene_gripper import SceneGripper
from effgrasp.synth.world import (
    TIMESTEP_S,
    Camera,
    Table,
    add_object,
    connect,
    render,
    reset_world,
)

log = logging.getLogger("effgrasp.synth")

def write_scene(client: int, out: str | Path, scene_id: str, records: list[dict[str, Any]], camera: Camera,
                gripper: SceneGripper, rng: np.random.Generator, renderer: str = "tiny", n_centres: int = 64,
                n_angles: int = 12, max_grasps: int = 300, validate: bool = False,
                min_grasps: int = 1, table: Table | None = None, randomized: dict[str, Any] | None = None,
                textures: Sequence[str] = ()) -> Path | None:
    """Drop the objects, settle, render, label and write one scene; ``None`` (nothing written) when an object
    fails to load, an object leaves the view or touches the image border, or fewer than ``min_grasps``
    grasps are found.  With ``validate`` only grasps that also succeed in :func:`effgrasp.synth.trials.grasp_trials`
    are written.  Returns the scene directory.

    ``randomized`` (the values of :func:`effgrasp.synth.randomize.draw`) turns on the randomised look
    (:mod:`effgrasp.synth.appearance`: the table's, the floor's, the background's and the objects' colours and
    ``textures``, lighting and shadows, the shiny objects' highlights; the camera's blur, white balance,
    exposure, gamma and noise) and the sensor depth written as
    ``0_<id>_stereo_depth.tiff`` (holes = 0) beside the perfect depth; records with ``"distractor": true``
    are clutter (not in the mask, not required to be visible or inside the image).  ``table`` is the
    support plane (default: the ground plane)."""
    plane = reset_world(client, table)
    bodies = []
    for record in records:
        body = add_object(client, record)
        if body < 0:
            return None
        bodies.append(body)
    if randomized is None:
        steps = settle(client, bodies)
    else:  # several objects on a tilted table: a looser tolerance, fewer steps and solver iterations
        dress(client, plane, bodies, records, randomized["rgb"], list(textures))
        pybullet.setPhysicsEngineParameter(numSolverIterations=10, physicsClientId=client)
        steps = settle(client, bodies, 360, 24, 5e-3)
    settled = []
    for record, body in zip(records, bodies, strict=True):
        position, orientation = pybullet.getBasePositionAndOrientation(body, physicsClientId=client)
        settled.append({**record, "position": [float(v) for v in position],
                        "orientation": [float(v) for v in orientation]})
    rgb, depth, segmentation = render(client, camera, renderer, None if randomized is None else randomized["rgb"]["light"])
    targets = [body for record, body in zip(records, bodies, strict=True) if not record.get("distractor")]
    objects = np.isin(segmentation, targets) if randomized is not None else (segmentation >= 0) & (segmentation != plane)
    for body in targets:
        if not (segmentation == body).any():
            return None
    if objects[0].any() or objects[-1].any() or objects[:, 0].any() or objects[:, -1].any():
        return None
    # the floor and background boxes (bodies below the support's id) are no place for grasps: height 0 there
    height_map = orthographic_height_map(depth, camera, table, ignore=(segmentation >= 0) & (segmentation < plane))
    grasps = label_grasps(height_map, camera, gripper, rng, n_centres, n_angles, max_grasps, table)
    scene = {"id": scene_id, "camera": camera.to_dict(), "gripper": gripper.to_dict(), "objects": settled,
             "physics": {"timestep": TIMESTEP_S, "gravity": [0.0, 0.0, -9.81], "settle_steps": steps},
             "pybullet_data": "relative to pybullet_data.getDataPath()"}
    if randomized is not None:
        scene.update(table=(table or Table()).to_dict(), randomization=randomized)
    if validate and len(grasps):
        from effgrasp.synth.trials import grasp_trials

        scene_with_depth = {**scene, "depth": depth}
        grasps = grasps[np.asarray([trial.success for trial in grasp_trials(scene_with_depth, grasps)], dtype=bool)]
    if len(grasps) < min_grasps:
        return None
    directory = Path(out) / scene_id
    directory.mkdir(parents=True, exist_ok=True)
    prefix = directory / f"0_{scene_id}_"
    if randomized is not None:
        from effgrasp.synth.sensors import camera_rgb

        rgb = highlights(rgb, depth, segmentation, camera, bodies, records, randomized["rgb"]["light"]["lightDirection"])
        rgb = camera_rgb(rgb, randomized["rgb"], rng)
    cv2.imwrite(f"{prefix}RGB.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(f"{prefix}mask.png", objects.astype(np.uint8) * 255)
    # (randomised scenes: the fastest zlib level; the fixed generator keeps the default, and its bytes)
    level = {} if randomized is None else {"compressionargs": {"level": 1}}
    tifffile.imwrite(f"{prefix}perfect_depth.tiff", depth.astype(np.float32), compression="zlib",
                     metadata=None, software=None, **level)
    if randomized is not None:
        from effgrasp.synth.sensors import sensor_depth

        tifffile.imwrite(f"{prefix}stereo_depth.tiff", sensor_depth(depth, randomized["sensor"], rng,
                                                                        (camera.fx, camera.fy, camera.cx, camera.cy)),
                         compression="zlib", compressionargs={"level": 1}, metadata=None, software=None)
    Path(f"{prefix}grasps.txt").write_text(jacquard_lines(grasps))
    scene["n_grasps"] = int(len(grasps))
    (directory / "scene.json").write_text(json.dumps(scene, indent=1, sort_keys=True))
    return directory


def generate_scenes(out: str | Path, scenes: int, res: int = 300, seed: int = 0, objects: str = "train",
                    objects_per_scene: int = 1, shape: str = "urdf", renderer: str = "tiny",
                    validate: bool = False, n_centres: int = 64, n_angles: int = 12, max_grasps: int = 300,
                    max_attempts: int = 20, camera_height: float = 0.6, view_width: float = 0.4,
                    gripper: SceneGripper | None = None, progress: bool = True, randomize: bool = False,
                    randomization: Randomization | None = None) -> list[Path]:
    """Generate ``scenes`` scenes under ``out`` (see the module doc); deterministic in ``seed``.

    Scene ``i`` draws from ``numpy.random.default_rng([seed, i])`` in a freshly reset world, so it does not
    depend on the other scenes; up to ``max_attempts`` draws are tried before giving up on it.

    Args:
        res: image size in pixels (square); the camera sees ``view_width`` metres of the plane from
            ``camera_height`` metres (0.4 m from 0.6 m: 750 px/m at res = 300).
        objects: ``train`` or ``test`` family of ``random_urdfs`` (ignored for primitive ``shape``s).
        shape: ``urdf`` (random_urdfs), ``bar`` (thin boxes lying flat), ``box`` or ``mixed`` (random_urdfs and
            flat rods, cylinders and slabs: :func:`effgrasp.synth.objects.sample_object_records`).
        renderer: ``tiny`` (TinyRenderer) or ``egl`` (falls back to tiny with a warning).
        randomize: draw camera, table, objects, clutter, lighting, colours and the depth sensor of every
            attempt from ``randomization`` (:mod:`effgrasp.synth.randomize`; default ranges when None) instead of
            the fixed top-down camera (``camera_height`` / ``view_width`` / ``objects_per_scene`` are then
            unused); writes ``stereo_depth.tiff`` too.  Off, the output is the same bytes as before the
            randomisation existed.
    Returns:
        The scene directories, in order.
    Raises:
        RuntimeError: a scene found no valid draw in ``max_attempts``.
    """
    from tqdm import tqdm

    family = object_family(objects)
    fov = 2.0 * math.degrees(math.atan(view_width / 2.0 / camera_height))
    camera = Camera(width=res, height=res, fov_deg=fov, eye=(0.0, 0.0, camera_height))
    gripper = gripper or SceneGripper()
    prefix = {"urdf": objects, "mixed": f"{objects}mixed"}.get(shape, shape)
    client, used = connect(renderer)
    directories = []
    textures_dir = tempfile.TemporaryDirectory() if randomize else None
    textures = texture_bank(textures_dir.name, seed=seed) if textures_dir is not None else []
    ranges = randomization or Randomization()
    try:
        for index in tqdm(range(scenes), disable=not progress, desc="scenes", unit="scene"):
            rng = np.random.default_rng([seed, index])
            scene_id = f"{prefix}{seed:04d}_{index:05d}"
            for _ in range(max_attempts):
                if randomize:
                    values = draw(rng, ranges, res)
                    camera, table = randomized_camera(values, res), Table.from_dict(values["table"])
                    records = randomized_records(rng, values, family, shape, table)
                    directory = write_scene(client, out, scene_id, records, camera, gripper, rng, used, n_centres,
                                            n_angles, max_grasps, validate, table=table, randomized=values,
                                            textures=textures)
                else:
                    records = sample_object_records(rng, family, objects_per_scene, shape)
                    directory = write_scene(client, out, scene_id, records, camera, gripper, rng, used, n_centres,
                                            n_angles, max_grasps, validate)
                if directory is not None:
                    directories.append(directory)
                    break
            else:
                raise RuntimeError(f"scene {scene_id}: no valid draw in {max_attempts} attempts")
    finally:
        pybullet.disconnect(client)
        if textures_dir is not None:
            textures_dir.cleanup()
    return directories


def randomized_camera(values: dict[str, Any], res: int) -> Camera:
    """The camera of :func:`effgrasp.synth.randomize.draw`'s values: it looks at ``look_at`` on the table from
    ``distance`` metres, its axis ``tilt_deg`` off world vertical toward ``azimuth_deg``; near/far planes
    sized to the distance (near 1 cm, so that close-ups do not clip tall objects)."""
    cam = values["camera"]
    table = Table.from_dict(values["table"])
    x, y = cam["look_at"]
    look = np.array([x, y, table.height_at(x, y)])
    tilt, azimuth = math.radians(cam["tilt_deg"]), math.radians(cam["azimuth_deg"])
    direction = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), math.cos(tilt)])
    eye = look + cam["distance"] * direction
    # far: beyond the floor and background of a finite table seen obliquely
    far = float(cam["distance"]) + (1.0 if table.size is None else 8.0)
    return Camera(width=res, height=res, fov_deg=cam["fov_deg"], eye=tuple(float(v) for v in eye), near=0.01,
                  far=far, look_at=tuple(float(v) for v in look),
                  principal_offset=tuple(float(v) for v in cam["principal_offset"]))


def randomized_records(rng: np.random.Generator, values: dict[str, Any], family: Sequence[int], shape: str,
                       table: Table) -> list[dict[str, Any]]:
    """Object records (:func:`sample_object_records` with the drawn count, extent range and spread, the kinds
    drawn by :func:`effgrasp.synth.objects.object_mix` of the drawn families' shares, each with its drawn
    ``look``; dropped onto the table) followed by the flat distractor plates (``"distractor": true``: static
    bodies lying on the table, so that they cost no settling)."""
    drawn = values["objects"]
    mix = object_mix(drawn["shares"], shape)
    records = sample_object_records(rng, family, drawn["count"], shape if mix is None else "mixed",
                                    tuple(drawn["extent_range"]), drawn["spread"], mix, drawn["sizes"])
    for record, look in zip(records, drawn["looks"], strict=True):
        record["look"] = look
        record["rgba"] = look["rgba"] or record["rgba"]
    x0, y0 = values["camera"]["look_at"]
    # apart, so that the objects fall side by side instead of onto each other (object-object contacts
    # make a physics step 4x dearer); an object that finds no free place in 20 draws is left out
    half_view = values["camera"]["distance"] * math.tan(math.radians(values["camera"]["fov_deg"]) / 2.0)
    placed: list[dict[str, Any]] = []
    for index, record in enumerate(records):
        size = record_extent(record)
        if not math.isfinite(size):  # random_urdfs 168's mesh has NaN vertices: never place it
            continue
        reach = max(0.42 * half_view - size / 2.0, 0.0)
        for _ in range(20):
            x, y = (float(v) for v in rng.uniform(-reach, reach, size=2))
            if all(math.dist((x + x0, y + y0), other["position"][:2]) >= 0.55 * (size + record_extent(other))
                   for other in placed):
                break
        else:
            continue
        lift = record["position"][2] - 0.06 * index  # sample_object_records stacked them 6 cm apart
        record["position"] = [x + x0, y + y0, lift + table.height_at(x + x0, y + y0)]
        placed.append(record)
    records = placed
    for plate in values["distractors"]:
        x, y = plate["xy"][0] + x0, plate["xy"][1] + y0
        _, orientation = pybullet.multiplyTransforms([0, 0, 0], table.quaternion, [0, 0, 0],
                                                     pybullet.getQuaternionFromEuler([0.0, 0.0, plate["yaw"]]))
        normal = table.rotation[:, 2] * plate["half_extents"][2]
        records.append(dict(kind="box", object_id=-1, half_extents=plate["half_extents"], mass=0.0,
                            position=[x + normal[0], y + normal[1], table.height_at(x, y) + normal[2]],
                            orientation=list(orientation), rgba=plate["rgba"], distractor=True))
    return records


MANIFEST = "manifest.json"
# What made a set besides its settings: bumped whenever the same settings give other scenes.  1: the generator
# before manifests recorded it (BLAS products and numpy's transcendental functions: last bits differed between
# hosts); 2: host-independent arithmetic (`effgrasp.synth.arithmetic.matmul`), content hashes.  Randomised sets:
# 3, the appearance (textures, looks, shadows, exposure, blur) and the object families of issue 41.
GENERATOR = 2
RANDOMIZED_GENERATOR = 3
# Manifest entries that describe a set's content and where it was made, not what was asked for: not compared.
RECORDED_ONLY = ("content", "environment")


def generation_manifest(scenes: int, settings: dict[str, Any]) -> dict[str, Any]:
    """The plain-data record of a generation: the count, every :func:`generate_scenes` setting (the
    function's defaults filled in for those not given, ``progress`` left out) and :data:`GENERATOR`
    (:data:`RANDOMIZED_GENERATOR` for a randomised set, so that older randomised folders are refused);
    randomised sets record the ranges in force (the defaults when none are given), so a change of the
    generator's defaults is a change of the set."""
    unknown = set(settings) - set(_GENERATE_DEFAULTS) - {"progress"}
    if unknown:
        raise TypeError(f"unknown generate_scenes settings {sorted(unknown)}")
    record = {**_GENERATE_DEFAULTS, **{key: value for key, value in settings.items() if key != "progress"}}
    ranges, gripper = record.get("randomization"), record.get("gripper")
    if record.get("randomize"):
        ranges = Randomization.from_dict(ranges) if isinstance(ranges, dict) else ranges or Randomization()
        record["randomization"] = ranges.to_dict()
    else:
        record["randomization"] = None
    record["gripper"] = (SceneGripper.from_dict(gripper) if isinstance(gripper, dict) else gripper or SceneGripper()).to_dict()
    generator = RANDOMIZED_GENERATOR if record.get("randomize") else GENERATOR
    return json.loads(json.dumps({"scenes": int(scenes), **record, "generator": generator}))


def _settings_of(manifest: dict[str, Any]) -> dict[str, Any]:
    """A manifest read from disk in the form :func:`generation_manifest` writes: a manifest of before
    :data:`GENERATOR` 2 recorded only the settings given (the rest were the defaults of then, taken to be
    today's) and no generator (1)."""
    record = {key: value for key, value in manifest.items() if key not in RECORDED_ONLY}
    settings = {key: value for key, value in record.items() if key not in ("scenes", "generator")}
    if not settings.get("randomize"):
        settings.pop("randomization", None)
    try:
        complete = generation_manifest(int(record.get("scenes", -1)), settings)
    except (TypeError, ValueError):
        return record
    complete["generator"] = record.get("generator", 1)
    return complete


def manifest_differences(found: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    """``"key: found -> wanted"`` for each setting in which two manifests differ (the recorded-only entries,
    :data:`RECORDED_ONLY`, are not compared; randomisation ranges are compared range by range)."""
    found, wanted = _settings_of(found), _settings_of(wanted)
    differences = []
    for key in sorted(set(found) | set(wanted)):
        old, new = found.get(key), wanted.get(key)
        if isinstance(old, dict) and isinstance(new, dict):
            differences += [f"{key}.{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(old) | set(new))
                            if old.get(k) != new.get(k)]
        elif old != new:
            differences.append(f"{key}: {old!r} -> {new!r}")
    return differences


def scene_folders(out: str | Path) -> list[Path]:
    """The scene folders (sub-folders holding a ``scene.json``) under ``out``, sorted by name."""
    out = Path(out)
    return sorted(p for p in out.iterdir() if (p / "scene.json").is_file()) if out.is_dir() else []


def scene_hash(directory: str | Path) -> str:
    """SHA-256 (hex) of one scene's content, independent of the image codecs' versions: each file in name
    order, its name and then its decoded pixels (PNG, TIFF: shape, dtype and bytes) or its bytes (text)."""
    digest = hashlib.sha256()
    for path in sorted(Path(directory).iterdir()):
        if not path.is_file():
            continue
        digest.update(path.name.encode() + b"\0")
        if path.suffix == ".png":
            pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        elif path.suffix in (".tif", ".tiff"):
            pixels = tifffile.imread(str(path))
        else:
            digest.update(path.read_bytes())
            continue
        digest.update(f"{pixels.shape}{pixels.dtype}".encode() + np.ascontiguousarray(pixels).tobytes())
    return digest.hexdigest()


def content_hash(out: str | Path) -> dict[str, Any]:
    """The content of the scene set under ``out``: ``{"sha256": hash of the whole set, "scenes": {id:
    scene_hash}}``; two copies of a set hold the same scenes exactly when their ``sha256`` agree (what
    :func:`ensure_scenes` records in ``manifest.json`` under ``"content"``)."""
    scenes = {folder.name: scene_hash(folder) for folder in scene_folders(out)}
    whole = hashlib.sha256("".join(f"{name} {value}\n" for name, value in scenes.items()).encode()).hexdigest()
    return {"sha256": whole, "scenes": scenes}


def _environment() -> dict[str, Any]:
    """Where a set was made (recorded, not compared): package versions and the processor."""
    import platform

    from effgrasp.precision import cpu_model

    return {"numpy": np.__version__, "opencv": cv2.__version__, "pybullet": pybullet.getAPIVersion(),
            "tifffile": tifffile.__version__, "machine": platform.machine(), "processor": cpu_model()}


def ensure_scenes(out: str | Path, scenes: int, regenerate: bool = False, **settings: Any) -> float:
    """Scenes of :func:`generate_scenes` under ``out``, generated only when ``out/manifest.json`` does not
    record this very set (:func:`generation_manifest`: the count, resolution, seed, family, randomisation,
    generator ...), then described in ``manifest.json`` (settings, ``content``: :func:`content_hash`,
    ``environment``).  Returns the seconds spent generating (0 when reused).

    Nothing is deleted unless asked: a folder that holds scenes of another set (its manifest differs, or it
    has scene folders and no manifest: not written here or by ``effgrasp-synth``), or whose scene folders are
    not the ones its manifest records, is a :class:`effgrasp.errors.DatasetError` naming what differs; with
    ``regenerate`` its scene folders (and the manifest) are removed first and the set is generated anew, so a
    smaller or changed run never reads old scenes.  Other files in ``out`` are left alone.
    """
    from effgrasp.errors import DatasetError

    out = Path(out)
    wanted = generation_manifest(scenes, settings)
    manifest = out / MANIFEST
    present = scene_folders(out)
    problem = None
    if manifest.is_file():
        try:
            found = json.loads(manifest.read_text())
        except ValueError:
            found = None
        if not isinstance(found, dict):
            problem = f"{manifest} is not a manifest"
        else:
            differences = manifest_differences(found, wanted)
            recorded = sorted(found.get("content", {}).get("scenes", {}))
            if differences:
                problem = f"it holds another set ({'; '.join(differences)})"
            elif recorded and recorded != [p.name for p in present]:
                problem = (f"its scene folders ({len(present)}) are not the {len(recorded)} its manifest records")
            else:
                log.info("reusing %d scenes in %s", scenes, out)
                return 0.0
    elif present:
        problem = f"it holds {len(present)} scene folders and no {MANIFEST} (not written by effgrasp's generator)"
    if problem is not None:
        if not regenerate:
            raise DatasetError(f"scene folder {out}: {problem}; pass regenerate=true to replace its scenes "
                               "(make demo / make pretrain: REGENERATE=1; pretrain.py: --regenerate), or choose "
                               "another folder")
        log.warning("scene folder %s: %s: removing its %d scenes (regenerate)", out, problem, len(present))
        for folder in present:
            shutil.rmtree(folder)
        manifest.unlink(missing_ok=True)
    started = time.time()
    out.mkdir(parents=True, exist_ok=True)
    generate_scenes(out, scenes, **settings)
    spent = time.time() - started
    record = {**wanted, "content": content_hash(out), "environment": _environment()}
    manifest.write_text(json.dumps(record, indent=1, sort_keys=True))
    log.info("generated %d scenes in %s in %.0f s (content %s)", scenes, out, spent, record["content"]["sha256"][:16])
    return spent


_GENERATE_DEFAULTS = {name: parameter.default for name, parameter in inspect.signature(generate_scenes).parameters.items()
                      if parameter.default is not inspect.Parameter.empty and name != "progress"}
