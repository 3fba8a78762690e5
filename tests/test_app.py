"""``effgrasp-app`` (effgrasp/app.py) end to end: the server started as a user starts it (``python -m
effgrasp.app``, a free port, the shipped checkpoints) with its own ``$TMPDIR``, ``$HOME`` and working folder, then

(a) plain HTTP: the routes, the upload limit, names that are not checkpoints (or uploads, or results) refused,
    bad input answered with the CLI's one-line message while the server keeps working, the JSON download
    byte-equal to what `effgrasp.predict.predict` writes for the same files and settings;
(b) a real browser: the OS Chromium (``/usr/bin/chromium``, Debian's ``chromium``; skipped where it is missing)
    driven by Playwright: the example frame detected with two checkpoints side by side, the grasp table read
    from the DOM and compared with `effgrasp.detector.GraspDetector.detect` on the same arrays (to the printed
    precision), the simulated trials compared with `effgrasp.synth.trials.execute`, the download, a bad upload's
    message, then a good upload again; a screenshot (``$EFFGRASP_APP_SCREENSHOT``, when set, gets a copy);
and last, that the server wrote nothing outside its temporary folder, which goes when it stops.
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np
import pytest
import tifffile
from compose import compose_config

from effgrasp.app import CHROMIUM, CHROMIUM_ARGS
from effgrasp.camera import load_camera_file
from effgrasp.detector import GraspDetector
from effgrasp.errors import InputError
from effgrasp.predict import predict
from effgrasp.predict_files import gripper_of

REPO = Path(__file__).resolve().parents[1]
CHECKPOINTS = [REPO / "weights" / "effgrasp_lite-d.ckpt", REPO / "weights" / "effgrasp_lite-rgbd-cornell.ckpt"]
UPLOAD_LIMIT_MB = 2
# the grasp table's columns: the record's field and the decimals the page prints (None: yes / no)
PRINTED = {"score": 3, "cx": 1, "cy": 1, "angle_deg": 1, "length_px": 1, "jaw_px": 1, "position_m.0": 3,
           "position_m.1": 3, "position_m.2": 3, "yaw_deg": 1, "opening_m": 3, "command.opening_m": 3,
           "command.tip_position_m.2": 3, "command.reached": None}


@dataclass
class App:
    url: str
    port: int
    root: Path  # the server's temporary folder
    dirs: dict[str, Path]  # its TMPDIR, HOME and working folder
    process: subprocess.Popen
    files: Path  # the test's own frames
    started_with: dict[str, list[str]]  # what the folders held once the server had started


def listing(folder: Path, leave_out: Path | None = None) -> list[str]:
    """Every file and folder under ``folder`` (relative paths, sorted), ``leave_out`` and what it holds left out."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if leave_out is None or not (p == leave_out or leave_out in p.parents))


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    base = tmp_path_factory.mktemp("app")
    dirs = {name: base / name for name in ("tmp", "home", "cwd")}
    for folder in dirs.values():
        folder.mkdir()
    env = {**os.environ, "TMPDIR": str(dirs["tmp"]), "HOME": str(dirs["home"]), "OMP_NUM_THREADS": "1",
           "PYTHONDONTWRITEBYTECODE": "1"}
    log = base / "server.log"
    with open(log, "w") as out:
        process = subprocess.Popen([sys.executable, "-m", "effgrasp.app", "--checkpoints", *map(str, CHECKPOINTS),
                                    "--max-upload-mb", str(UPLOAD_LIMIT_MB)], cwd=dirs["cwd"], env=env,
                                   stdout=out, stderr=subprocess.STDOUT)
    deadline, found = time.monotonic() + 120, None
    while found is None and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
        found = re.search(r"http://127\.0\.0\.1:(\d+)/", log.read_text())
    assert found, f"effgrasp-app did not start: {log.read_text()[-2000:]}"
    (root,) = dirs["tmp"].glob("effgrasp-app-*")
    # what the libraries write as they are imported (matplotlib's font cache in a $HOME without one) is theirs;
    # what the requests make must stay in the app's folder
    started_with = {name: listing(folder, root) for name, folder in dirs.items()}
    yield App(found.group(0), int(found.group(1)), root, dirs, process, base / "files", started_with)
    if process.poll() is None:
        process.kill()
        process.wait(30)


def call(app: App, method: str, path: str, body: bytes | dict | None = None, headers: dict | None = None
         ) -> tuple[int, bytes, dict]:
    """``(status, body, headers)`` of one request; a dict body is sent as JSON."""
    connection = http.client.HTTPConnection("127.0.0.1", app.port, timeout=120)
    if isinstance(body, dict):
        body, headers = json.dumps(body).encode(), {"Content-Type": "application/json", **(headers or {})}
    connection.request(method, path, body=body, headers=headers or {})
    response = connection.getresponse()
    data = response.read()
    connection.close()
    return response.status, data, dict(response.getheaders())


def upload(app: App, path: Path, name: str | None = None) -> str:
    status, data, _ = call(app, "POST", f"/api/upload?name={quote(name or path.name)}", path.read_bytes())
    assert status == 200, data
    return json.loads(data)["token"]


def detect(app: App, **request) -> list[dict]:
    request.setdefault("k", 5)
    status, data, _ = call(app, "POST", "/api/detect", request)
    assert status == 200, data
    return json.loads(data)["results"]


def examples(app: App) -> list[Path]:
    """The example scene folders (generated by the server on the first call)."""
    status, data, _ = call(app, "GET", "/api/examples")
    assert status == 200, data
    return [app.root / "examples" / e["name"] for e in json.loads(data)["examples"]]


def example_files(scene: Path) -> dict[str, Path]:
    return {"rgb": next(scene.glob("*_RGB.png")), "depth": next(scene.glob("*_perfect_depth.tiff")),
            "camera": scene / "scene.json"}


def frames(app: App) -> dict[str, Path]:
    """The test's frames (made once): the first example as a driver writes it (RGB PNG, uint16 millimetre PNG),
    and the bad files."""
    folder = app.files
    if not folder.is_dir():
        folder.mkdir()
        files = example_files(examples(app)[0])
        rgb = cv2.imread(str(files["rgb"]))
        depth = tifffile.imread(files["depth"])
        cv2.imwrite(str(folder / "frame_rgb.png"), rgb)
        cv2.imwrite(str(folder / "frame_depth.png"), np.round(depth * 1000).astype(np.uint16))
        (folder / "notes.png").write_text("not an image\n")
        cv2.imwrite(str(folder / "rgb_as_depth.png"), rgb)
        np.save(folder / "holes.npy", np.zeros(depth.shape, np.float32))
        np.save(folder / "small_depth.npy", cv2.resize(depth, (240, 180)))
    return {path.name: path for path in folder.iterdir()}


def cli(tmp_path: Path, cwd: Path | None, monkeypatch, *overrides: str) -> Path:
    """`effgrasp.predict.predict` (what ``effgrasp-predict`` runs) on ``overrides``, from ``cwd``; returns
    its output folder."""
    out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
    if cwd is not None:
        monkeypatch.chdir(cwd)
    predict(compose_config("predict", [*overrides, f"out={out}"], tmp_path))
    return out


def cli_error(tmp_path: Path, cwd: Path, monkeypatch, *overrides: str) -> str:
    with pytest.raises(InputError) as raised:
        cli(tmp_path, cwd, monkeypatch, *overrides)
    return str(raised.value)


# ------------------------------------------------------------------------------------------------- (a) HTTP


def test_routes_and_what_the_page_is_told(app):
    status, page, headers = call(app, "GET", "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b"<title>effgrasp-app</title>" in page and b'id="detect"' in page
    status, data, _ = call(app, "GET", "/api/config")
    config = json.loads(data)
    assert [(c["label"], c["modality"]) for c in config["checkpoints"]] == [
        ("effgrasp_lite-d", "d"), ("effgrasp_lite-rgbd-cornell", "rgbd")]
    assert config["grippers"][0] == "default" and "robotiq_2f85" in config["grippers"]
    assert config["max_upload_bytes"] == UPLOAD_LIMIT_MB * 10**6
    assert call(app, "GET", "/nothing-here")[0] == 404
    # other pages cannot drive it: another Host (DNS rebinding) or another Origin is refused
    assert call(app, "GET", "/api/config", headers={"Host": f"evil.example:{app.port}"})[0] == 403
    assert call(app, "POST", "/api/detect", {"checkpoints": [0]}, {"Origin": "http://evil.example"})[0] == 403


def test_uploads_beyond_the_limit_are_refused_with_a_message(app):
    connection = http.client.HTTPConnection("127.0.0.1", app.port, timeout=60)
    connection.putrequest("POST", "/api/upload?name=huge.png")
    connection.putheader("Content-Length", str(UPLOAD_LIMIT_MB * 10**6 + 1))
    connection.endheaders()  # the body is never sent: the server answers from the header
    response = connection.getresponse()
    message = json.loads(response.read())["error"]
    connection.close()
    assert response.status == 413
    assert message == ("huge.png: 2.0 MB is more than this app's upload limit of 2.0 MB "
                       "(effgrasp-app --max-upload-mb)")
    assert call(app, "POST", "/api/upload?name=small.png", b"x" * 1000)[0] == 200  # the server goes on


@pytest.mark.parametrize("name", ["../weights/effgrasp_lite-d.ckpt", str(CHECKPOINTS[0]), "/etc/passwd", 2, -1,
                                  True, None, 0.0, "effgrasp_lite"])
def test_names_that_are_not_checkpoints_are_refused(app, name):
    status, data, _ = call(app, "POST", "/api/detect", {"checkpoints": [name], "example": "x"})
    assert status == 400
    assert "not one of this app's checkpoints (0: effgrasp_lite-d, 1: effgrasp_lite-rgbd-cornell)" in json.loads(
        data)["error"]


def test_files_are_named_by_the_servers_tokens_only(app):
    for token in ("../../../etc/passwd", str(CHECKPOINTS[0]), "0123456789abcdef"):
        status, data, _ = call(app, "POST", "/api/detect", {"checkpoints": [0], "depth": token})
        assert status == 400 and "is not an upload of this page" in json.loads(data)["error"]
    assert call(app, "POST", "/api/detect", {"checkpoints": [0], "example": "../../etc"})[0] == 400
    assert call(app, "GET", "/api/results/0123456789abcdef/grasps.json")[0] == 404
    assert call(app, "GET", "/api/results/../../../../etc/passwd/grasps.json")[0] == 404
    token = upload(app, frames(app)["notes.png"], name="../../../outside/evil name.png")
    assert (app.root / "uploads" / token / "evil_name.png").read_bytes() == b"not an image\n"


def bad_cases(files: dict[str, Path]) -> dict[str, tuple]:
    """name -> (checkpoint index, request files {key: test file}, depth scale, predict's overrides)."""
    d, rgbd = (f"ckpt_path={path}" for path in CHECKPOINTS)
    return {
        "not an image": (1, {"rgb": "notes.png", "depth": "frame_depth.png"}, 0.001,
                         (rgbd, "rgb=notes.png", "depth=frame_depth.png", "depth_scale=0.001")),
        "an RGB PNG as depth": (0, {"depth": "rgb_as_depth.png"}, 1.0, (d, "depth=rgb_as_depth.png")),
        "millimetres read as metres": (0, {"depth": "frame_depth.png"}, 1.0, (d, "depth=frame_depth.png")),
        "all holes": (0, {"depth": "holes.npy"}, 1.0, (d, "depth=holes.npy")),
        "mismatched sizes": (1, {"rgb": "frame_rgb.png", "depth": "small_depth.npy"}, 1.0,
                             (rgbd, "rgb=frame_rgb.png", "depth=small_depth.npy")),
        "an RGB-D checkpoint without colour": (1, {"depth": "frame_depth.png"}, 0.001,
                                               (rgbd, "depth=frame_depth.png", "depth_scale=0.001")),
    }


@pytest.mark.parametrize("case", list(bad_cases({})))
def test_bad_input_gets_the_clis_one_line_message_and_the_server_goes_on(app, case, tmp_path, monkeypatch):
    files = frames(app)
    index, given, depth_scale, overrides = bad_cases(files)[case]
    tokens = {key: upload(app, files[name]) for key, name in given.items()}
    (result,) = detect(app, checkpoints=[index], depth_scale=depth_scale, **tokens)
    expected = cli_error(tmp_path, files["frame_rgb.png"].parent, monkeypatch, *overrides)
    assert result == {"ok": False, "checkpoint": ["effgrasp_lite-d", "effgrasp_lite-rgbd-cornell"][index],
                      "error": expected}
    assert "\n" not in expected and str(app.root) not in result["error"]
    good = detect(app, checkpoints=[0], depth=upload(app, files["frame_depth.png"]), depth_scale=0.001)
    assert good[0]["ok"] and good[0]["grasps"]


def download(app: App, result: dict) -> bytes:
    status, data, headers = call(app, "GET", f"/api/results/{result['result']}/grasps.json")
    assert status == 200
    assert headers["Content-Disposition"] == f'attachment; filename="{result["download"]}"'
    return data


def test_the_json_download_is_what_effgrasp_predict_writes(app, tmp_path, monkeypatch):
    """Uploads with typed intrinsics (both checkpoints side by side) and an example frame with its camera file:
    each download is byte for byte the ``<stem>_grasps.json`` that ``effgrasp-predict`` writes for the same
    files and settings (grasps, gripper commands, settings, checkpoint)."""
    files = frames(app)
    camera = {"fx": 720.0, "fy": 720.0, "cx": 239.5, "cy": 239.5}
    tokens = {"rgb": upload(app, files["frame_rgb.png"]), "depth": upload(app, files["frame_depth.png"])}
    results = detect(app, checkpoints=[0, "effgrasp_lite-rgbd-cornell"], depth_scale=0.001, intrinsics=camera,
                     k=4, **tokens)
    intrinsics = "intrinsics={" + ",".join(f"{key}:{value}" for key, value in camera.items()) + "}"
    for ckpt, result in zip(CHECKPOINTS, results, strict=True):
        out = cli(tmp_path, None, monkeypatch, f"ckpt_path={ckpt}", f"rgb={files['frame_rgb.png']}",
                  f"depth={files['frame_depth.png']}", "depth_scale=0.001", intrinsics, "k=4")
        written = (out / "frame_rgb_grasps.json").read_bytes()
        assert result["ok"] and len(result["grasps"]) == 4 and all("command" in g for g in result["grasps"])
        assert json.loads(download(app, result))["grasps"] == json.loads(written)["grasps"]
        assert download(app, result) == written
    scene = example_files(examples(app)[1])
    (result,) = detect(app, checkpoints=[0], example=scene["rgb"].parent.name, gripper="robotiq_2f85")
    out = cli(tmp_path, None, monkeypatch, f"ckpt_path={CHECKPOINTS[0]}", "gripper=robotiq_2f85",
              *(f"{key}={path}" for key, path in scene.items()))
    assert download(app, result) == (out / f"{scene['rgb'].stem}_grasps.json").read_bytes()


def test_the_package_ships_the_page_and_the_entry_point():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["effgrasp-app"] == "effgrasp.app:main"
    patterns = project["tool"]["setuptools"]["package-data"]["effgrasp"]
    assert any(fnmatch("app_page.html", pattern) for pattern in patterns)
    assert any(dev.startswith("playwright==") for dev in project["project"]["optional-dependencies"]["dev"])


# ------------------------------------------------------------------------------------------------- (b) browser


def printed_rows(page, column: int) -> list[dict[str, str]]:
    """The grasp table of the ``column``-th result, as printed: ``[{data-field: text}]`` best first."""
    return page.evaluate("""(column) => [...document.querySelector(`.grasp-table[data-column="${column}"]`)
        .querySelectorAll('table.grasps tbody tr')].map((tr) => Object.fromEntries(
        [...tr.querySelectorAll('td')].map((td) => [td.dataset.field, td.textContent])))""", column)


def field(record: dict, path: str):
    """``record``'s value at a dotted ``path`` (list items by index); None where it has none."""
    for key in path.split("."):
        if record is None:
            return None
        record = record[int(key)] if isinstance(record, list) else record.get(key)
    return record


def assert_table_is(rows: list[dict[str, str]], grasps: list) -> None:
    """The printed table holds ``grasps`` (`GraspDetector.detect`'s) to the printed precision."""
    assert len(rows) == len(grasps) > 0
    for row, grasp in zip(rows, grasps, strict=True):
        record = grasp.to_record()
        for path, decimals in PRINTED.items():
            value = field(record, path)
            if value is None:
                assert row[path] == "", (path, row[path])
            elif decimals is None:
                assert row[path] == ("yes" if value else "no")
            else:
                assert abs(float(row[path]) - value) <= 0.5 * 10**-decimals + 1e-9, (path, row[path], value)


def wait_for_run(page, run: int) -> None:
    """Until the page has shown its ``run``-th detection (selectors only: the page's Content-Security-Policy
    refuses the ``eval`` of Playwright's ``wait_for_function``)."""
    page.locator(f"#results[data-run='{run}']").wait_for(state="attached", timeout=90_000)


@pytest.mark.skipif(not CHROMIUM.exists(), reason=f"{CHROMIUM} not found: the OS Chromium (Debian's chromium "
                                                  "package; .ci/run installs it) drives the browser test")
def test_the_page_in_chromium(app, tmp_path, monkeypatch):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (the dev extra) is not installed")
    files, scene = frames(app), example_files(examples(app)[0])
    rgb, depth = cv2.imread(str(scene["rgb"]))[..., ::-1], tifffile.imread(scene["depth"])
    camera, _ = load_camera_file(scene["camera"])
    gripper = gripper_of(compose_config("predict", [f"ckpt_path={CHECKPOINTS[0]}"]))
    detectors = [GraspDetector.from_checkpoint(path, gripper=gripper) for path in CHECKPOINTS]
    with sync_api.sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS), headless=True,
            accept_downloads=True, viewport={"width": 1500, "height": 1000})
        try:
            page = context.new_page()
            page.goto(app.url)
            page.locator("body[data-ready='1']").wait_for(state="attached", timeout=90_000)
            # the example frame, the depth file beside the RGB-D fine-tune
            page.select_option("#example", scene["rgb"].parent.name)
            page.select_option("#ckpt-a", "0")
            page.select_option("#ckpt-b", "1")
            page.click("#detect")
            wait_for_run(page, 1)
            assert page.locator(".result").count() == 2 and page.locator("#error").is_hidden()
            for column, detector in enumerate(detectors):
                assert_table_is(printed_rows(page, column), detector.detect(rgb, depth, k=5, intrinsics=camera))
            assert page.locator(".result .maps img").count() == 6 and page.locator(".result .pictures img").count() == 4
            # each grasp's simulated trial, as effgrasp.synth.trials.execute gives it
            sync_api.expect(page.locator(".grasp-table[data-trials='done']")).to_have_count(2, timeout=60_000)
            from effgrasp.synth.trials import execute

            grasps = detectors[0].detect(rgb, depth, k=5, intrinsics=camera)
            causes = [execute(scene["rgb"].parent, g.command, gripper).cause.replace("_", " ") for g in grasps]
            assert [row["trial"] for row in printed_rows(page, 0)] == causes
            screenshot = tmp_path / "app.png"
            page.screenshot(path=str(screenshot), full_page=True)
            assert screenshot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            if os.environ.get("EFFGRASP_APP_SCREENSHOT"):
                shutil.copy(screenshot, os.environ["EFFGRASP_APP_SCREENSHOT"])
            # the download is effgrasp-predict's JSON for the same files
            with page.expect_download() as info:
                page.locator(".result").nth(0).locator("a.download").click()
            out = cli(tmp_path, None, monkeypatch, f"ckpt_path={CHECKPOINTS[0]}",
                      *(f"{key}={path}" for key, path in scene.items()))
            assert Path(info.value.path()).read_bytes() == (out / f"{scene['rgb'].stem}_grasps.json").read_bytes()
            # a bad upload shows the CLI's message; then a good one works again
            page.select_option("#ckpt-b", "")
            page.set_input_files("#depth-file", str(files["rgb_as_depth.png"]))
            sync_api.expect(page.locator("#depth-state")).to_contain_text("kB sent")
            page.click("#detect")
            wait_for_run(page, 2)
            expected = cli_error(tmp_path, files["frame_rgb.png"].parent, monkeypatch, f"ckpt_path={CHECKPOINTS[0]}",
                                 "depth=rgb_as_depth.png")
            assert page.locator(".result .error").text_content() == expected
            page.set_input_files("#depth-file", str(files["frame_depth.png"]))
            sync_api.expect(page.locator("#depth-state")).to_contain_text("kB sent")
            page.fill("#depth-scale", "0.001")
            for key in ("fx", "fy", "cx", "cy"):
                page.fill(f"#{key}", repr(getattr(camera, key)))
            page.click("#detect")
            wait_for_run(page, 3)
            millimetres = cv2.imread(str(files["frame_depth.png"]), cv2.IMREAD_UNCHANGED)
            assert_table_is(printed_rows(page, 0), detectors[0].detect(depth=millimetres, depth_scale=0.001, k=5,
                                                                       intrinsics=camera))
            assert page.locator("#error").is_hidden() and page.locator(".result .error").count() == 0
        finally:
            context.close()


# ------------------------------------------------------------------------------------------------- last


def test_nothing_is_written_outside_the_temporary_folder(app):
    """After the requests above: $HOME, the working folder and $TMPDIR (but for the app's folder) hold what they
    held when the server had started (the working folder nothing), nothing is new beside the checkpoints;
    stopped (SIGTERM), the app removes its folder."""
    examples(app)  # at least the examples, when this test runs alone
    assert {name: listing(folder, app.root) for name, folder in app.dirs.items()} == app.started_with
    assert app.started_with["cwd"] == [] and list(app.dirs["tmp"].iterdir()) == [app.root]
    assert sorted(p.name for p in CHECKPOINTS[0].parent.iterdir()) == [
        "README.md", "effgrasp_lite-d.ckpt", "effgrasp_lite-rgbd-cornell.ckpt"]
    app.process.terminate()
    assert app.process.wait(30) == 0
    assert not list(app.dirs["tmp"].iterdir())
