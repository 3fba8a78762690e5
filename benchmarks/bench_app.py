"""Speed of ``effgrasp-app``'s page (issue 42, item 5): the response to a click on "Detect grasps" for a 640×480
frame, the first one after the server started and warm ones after it, and the page's own overhead on top of
`effgrasp.detector.GraspDetector`'s detection.

Usage: ``.venv/bin/python benchmarks/bench_app.py [--threads 2] [--repeats 10]``; ``measure()`` returns the
figures for ``benchmarks/run_all.py``. The server (`effgrasp.app.make_server`, the shipped
``weights/effgrasp_lite-d.ckpt``) runs in this process; the frame (`scene_frame`) is one of the page's example
scenes (`effgrasp.app_state.EXAMPLES`: three unseen objects, 480×480) widened to 640×480 by repeating its edges,
written as a camera driver writes it (an RGB PNG and a 16-bit millimetre depth PNG with 2 % holes) and uploaded
once before the first click; intrinsics typed in, k = 5. (A frame of random pixels, as bench_detector.py uses,
is no picture: PNG and JPEG cost several times more on it than on a camera's image.)

- In the OS Chromium (``/usr/bin/chromium`` driven by Playwright, as tests/test_app.py does; where either is
  missing, plain HTTP instead, and the note says so): the time from the click to the results shown, all the
  pictures decoded (the page's ``window.effgraspTiming.shown_ms``).
- Over plain HTTP (always): the ``POST /api/detect`` round trip, the JSON parsed.
- Overhead: the response time less the detection inside it (``timings.detect_ms``: the server's wall time of
  ``infer_batch``: preprocessing, net, decoding, metric fields, gripper commands). What is left is the page's
  own: the request, the predict steps around the net (config checks, the frame's files read, on the first
  click only: later clicks on the same frame reuse the decoded arrays), the JSON written, the pictures drawn
  and encoded, the response and, in the browser, its rendering. Goal: at most 100 ms.

Times are medians over ``repeats`` clicks (spread: inter-quartile range); the first click is one measurement.
Every figure carries the CPU's flags and the load average before and after (two cores shared: read the load).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import torch

from effgrasp.app import CHROMIUM, CHROMIUM_ARGS, make_server, start_in_thread
from effgrasp.app_state import EXAMPLES
from effgrasp.camera import load_camera_file
from effgrasp.precision import cpu_info

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT = REPO / "weights" / "effgrasp_lite-d.ckpt"
GOAL_MS = 100.0


def scene_frame(folder: Path) -> tuple[Path, Path, dict[str, float]]:
    """``(RGB PNG, uint16 mm depth PNG, intrinsics)`` of a 640×480 frame made from an example scene (module doc)."""
    import cv2
    import tifffile

    from effgrasp.synth.generate import generate_scenes

    settings = {k: v for k, v in EXAMPLES.items() if k != "scenes"}
    (scene,) = generate_scenes(folder / "scene", 1, progress=False, **settings)
    pad = (640 - EXAMPLES["res"]) // 2
    rgb = cv2.copyMakeBorder(cv2.imread(str(next(scene.glob("*_RGB.png")))), 0, 0, pad, pad, cv2.BORDER_REPLICATE)
    depth = cv2.copyMakeBorder(tifffile.imread(next(scene.glob("*_perfect_depth.tiff"))), 0, 0, pad, pad,
                               cv2.BORDER_REPLICATE)
    millimetres = np.round(depth * 1000.0).astype(np.uint16)
    millimetres[np.random.default_rng(0).random(millimetres.shape) < 0.02] = 0
    cv2.imwrite(str(folder / "frame_rgb.png"), rgb)
    cv2.imwrite(str(folder / "frame_depth.png"), millimetres)
    camera, _ = load_camera_file(scene / "scene.json")
    intrinsics = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx + pad, "cy": camera.cy}
    return folder / "frame_rgb.png", folder / "frame_depth.png", intrinsics


def cpu_flags() -> str:
    """The vector / matrix extensions of this CPU that the precision policy reads (as run_all.py prints them)."""
    flags = cpu_info().get("flags", "").split()
    wanted = [f for f in flags if f.startswith(("avx512", "amx")) or f in ("avx2", "avx_vnni")]
    return " ".join(wanted) + ("" if any("bf16" in f for f in flags) else " (no bf16 instructions)")


def http_clicks(url: str, request: dict, clicks: int) -> list[tuple[float, float]]:
    """``[(round trip ms, detect_ms)]`` of ``clicks`` detect requests."""
    times = []
    for _ in range(clicks):
        body = json.dumps(request).encode()
        started = time.perf_counter()
        post = urllib.request.Request(url + "api/detect", data=body, headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(post) as reply:
            result = json.loads(reply.read())["results"][0]
        times.append(((time.perf_counter() - started) * 1e3, result["timings"]["detect_ms"]))
    return times


def upload(url: str, path: Path) -> str:
    post = urllib.request.Request(f"{url}api/upload?name={path.name}", data=path.read_bytes())
    with urllib.request.urlopen(post) as reply:
        return json.loads(reply.read())["token"]


def browser_clicks(url: str, rgb: Path, depth: Path, intrinsics: dict, clicks: int) -> list[tuple[float, float]]:
    """``[(click to shown ms, detect_ms)]`` of ``clicks`` clicks on the page in the OS Chromium."""
    from playwright.sync_api import sync_playwright

    times = []
    with sync_playwright() as playwright, tempfile.TemporaryDirectory() as profile:
        context = playwright.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM),
                                                                args=list(CHROMIUM_ARGS), headless=True)
        page = context.new_page()
        page.goto(url)
        page.locator("body[data-ready='1']").wait_for(state="attached", timeout=120_000)
        for kind, path in (("rgb", rgb), ("depth", depth)):  # uploaded before the first click, as a user does
            page.set_input_files(f"#{kind}-file", str(path))
            page.locator(f"#{kind}-state", has_text="kB sent").wait_for(timeout=60_000)
        page.fill("#depth-scale", "0.001")
        for key, value in intrinsics.items():
            page.fill(f"#{key}", repr(value))
        for run in range(1, clicks + 1):
            page.click("#detect")
            page.locator(f"#results[data-run='{run}']").wait_for(state="attached", timeout=120_000)
            timing = page.evaluate("() => window.effgraspTiming")
            times.append((timing["shown_ms"], timing["results"][0]["detect_ms"]))
        context.close()
    return times


def figures(label: str, times: list[tuple[float, float]], note: str, common: dict) -> dict[str, dict]:
    """The first-click, warm and overhead figures of one way of clicking."""
    total = np.array([t for t, _ in times])
    overhead = np.array([t - d for t, d in times])
    warm, warm_overhead = total[1:], overhead[1:]

    def figure(value: float, spread: float | None, runs: int, what: str, goal: bool = False) -> dict:
        return {"value": float(value), "unit": "ms", "spread": spread, "reference_value": None, "ratio": None,
                "runs": runs, "goal": f"<= {GOAL_MS:.0f} ms" if goal else None,
                "met": bool(value <= GOAL_MS) if goal else None, "note": f"{what}; {note}", **common}

    def iqr(values: np.ndarray) -> float:
        q1, q3 = np.percentile(values, [25, 75])
        return float(q3 - q1)

    return {
        f"app {label}: first response after a click": figure(total[0], None, 1, "the server's first detection"),
        f"app {label}: warm response": figure(np.median(warm), iqr(warm), len(warm), "later clicks, same frame"),
        f"app {label}: overhead on top of detect, first click": figure(
            overhead[0], None, 1, "response less the detection (the frame's files read)", goal=True),
        f"app {label}: overhead on top of detect, warm": figure(
            np.median(warm_overhead), iqr(warm_overhead), len(warm), "response less the detection", goal=True),
    }


def measure(threads: int = 2, repeats: int = 10) -> dict[str, dict]:
    """The figures of the module doc: in Chromium (where it is installed) and over plain HTTP, each on a freshly
    started server."""
    torch.set_num_threads(threads)
    load_before = os.getloadavg()[0]
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as folder:
        rgb, depth, intrinsics = scene_frame(Path(folder))
        ways = (["Chromium"] if CHROMIUM.exists() and importlib.util.find_spec("playwright") else []) + ["HTTP"]
        results = {}
        for way in ways:
            server = make_server([str(CHECKPOINT)])
            start_in_thread(server)
            try:
                if way == "Chromium":
                    results[way] = browser_clicks(server.url, rgb, depth, intrinsics, repeats + 1)
                else:
                    request = {"checkpoints": [0], "rgb": upload(server.url, rgb), "depth": upload(server.url, depth),
                               "depth_scale": 0.001, "intrinsics": intrinsics, "k": 5}
                    results[way] = http_clicks(server.url, request, repeats + 1)
            finally:
                server.close()
    common = {"cpu_flags": cpu_flags(), "load_before": round(load_before, 2),
              "load_after": round(os.getloadavg()[0], 2)}
    note = (f"640x480 scene: RGB PNG + 16-bit mm depth PNG, intrinsics, k = 5, {CHECKPOINT.name}, {threads} threads"
            + ("" if "Chromium" in ways else "; no Chromium here: HTTP only"))
    for way, times in results.items():
        out.update(figures("in Chromium" if way == "Chromium" else "over HTTP", times, note, common))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    found = measure(args.threads, args.repeats)
    first = next(iter(found.values()))
    print(f"CPU flags: {first['cpu_flags']}; load average {first['load_before']} before, {first['load_after']} after")
    for name, figure in found.items():
        spread = "" if figure["spread"] is None else f" (IQR {figure['spread']:.1f})"
        goal = "" if figure["goal"] is None else f"; goal {figure['goal']}: {'met' if figure['met'] else 'not met'}"
        print(f"{name}: {figure['value']:.1f} ms{spread}{goal}")


if __name__ == "__main__":
    main()
