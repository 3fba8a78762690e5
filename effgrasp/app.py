"""``effgrasp-app``: a local web page to try a checkpoint on your own frames.

    effgrasp-app [--checkpoints FILE|DIR ...] [--port N] [--host 127.0.0.1] [--max-upload-mb 32]
                 [--device cpu] [--precision NAME] [--runtime torch|onnxruntime] [--open]

Serves ``http://127.0.0.1:PORT/`` (a free port unless ``--port`` is given; the address is printed) with the
checkpoints given (default: the shipped ``weights/*.ckpt``) loaded and ready. On the page: upload an RGB and/or
a depth image (PNG 8/16-bit, JPEG, TIFF, NPY; ``depth scale`` as ``effgrasp-predict``'s ``depth_scale``) with
intrinsics (fx, fy, cx, cy) or a camera file, or pick an example frame (generated scenes), choose a checkpoint
(and a second one to see beside it), k, the score threshold and the gripper (``conf/gripper/``), and see the
top-k grasps drawn on the colour and depth images, the q / angle / width maps, and the table of grasps in
pixels and, with intrinsics, in metres with the gripper's command; on an example frame each grasp's simulated
trial and its cause. "Download JSON" gives the ``<stem>_grasps.json`` that ``effgrasp-predict`` writes for that
frame with the same settings. Bad input shows the CLI's one-line message; the page keeps working.
What is computed and how: `effgrasp.app_state` (the predict steps), `effgrasp.app_record` (the pictures);
the page itself is ``effgrasp/app_page.html`` (package data).

Why Python's standard library (``http.server.ThreadingHTTPServer``) and one plain HTML/JS page, not Gradio (the
ML community's usual choice for such pages): Gradio brings about 40 packages into the install (fastapi,
uvicorn, pydantic, its own frontend, ...) for a page of a few inputs, a table and six pictures; the standard
library adds no dependency, the page's own overhead on top of ``detect`` stays small and measurable
(benchmarks/bench_app.py), and the tests drive it simply (plain HTTP, and Chromium through Playwright).

Routes: ``GET /`` the page; ``GET /api/config`` checkpoints (index, label, modality), grippers, the upload
limit; ``GET /api/examples`` the example frames (made on first call); ``POST /api/upload?name=FILE`` the file's
bytes as the body (at most ``--max-upload-mb``; 413 beyond), answered with a token; ``POST /api/detect`` a JSON
request naming checkpoints by index or label and files by token (never a path); ``GET
/api/results/TOKEN/grasps.json`` the download; ``POST /api/trials`` ``{"result": TOKEN}``. The server has no
users or passwords: it listens on 127.0.0.1 and answers only requests whose ``Host`` is that address (and whose
``Origin``, when sent, is the page's), so that other web pages cannot drive it. It writes only inside its own
temporary folder (``effgrasp-app-*`` under ``$TMPDIR``), removed when it stops.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import traceback
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from effgrasp.app_state import AppState, RequestError, checkpoint_paths
from effgrasp.errors import USER_ERRORS

log = logging.getLogger("effgrasp.app")

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CHECKPOINTS = REPO / "weights"
MAX_REQUEST_BYTES = 64 << 10  # a detect / trials request (JSON); uploads have their own limit
LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]")
# The OS Chromium (Debian's chromium) headless, as tests/test_app.py and benchmarks/bench_app.py drive the page
# with Playwright (``executable_path=CHROMIUM``, a fresh profile folder): as root it needs --no-sandbox, and on a
# machine that refuses outside connections the networking flags keep it from waiting on them.
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ("--no-sandbox", "--headless", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")


def page_html() -> bytes:
    """The page (``effgrasp/app_page.html``, package data)."""
    return resources.files("effgrasp").joinpath("app_page.html").read_bytes()


def upload_limit_message(name: str, size: int, limit: int) -> str:
    """The one-line message of an upload beyond the limit (the page says the same before it sends it)."""
    return (f"{name}: {size / 1e6:.1f} MB is more than this app's upload limit of {limit / 1e6:.1f} MB "
            "(effgrasp-app --max-upload-mb)")


class AppHandler(BaseHTTPRequestHandler):
    """The routes of the module doc over an `effgrasp.app_state.AppState` (``server.state``)."""

    server_version = "effgrasp-app"
    protocol_version = "HTTP/1.1"

    @property
    def state(self) -> AppState:
        return self.server.state  # type: ignore[attr-defined]

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        log.debug("%s %s", self.address_string(), format % args)

    # ------------------------------------------------------------------------------------------- replies
    def reply(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def reply_json(self, status: int, payload: Any) -> None:
        self.reply(status, json.dumps(payload).encode(), "application/json")

    def refuse(self, status: int, message: str) -> None:
        """An error reply; the connection then closes (a body left unread must not be taken for a request)."""
        self.close_connection = True
        self.reply_json(status, {"error": message})

    # ------------------------------------------------------------------------------------------- checks
    def local_request(self) -> bool:
        """Whether ``Host`` names this server's loopback address (and ``Origin``, when sent, this page)."""
        host = self.headers.get("Host", "")
        address, port = self.server.server_address[:2]
        if host not in {f"{name}:{port}" for name in (*LOCAL_HOSTS, address)}:
            return False
        origin = self.headers.get("Origin")
        return origin is None or origin == f"http://{host}"

    def body(self, limit: int, name: str = "request") -> bytes:
        """The request's body, at most ``limit`` bytes (`RequestError` 411 / 413 before reading more)."""
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            raise RequestError(411, "the request has no Content-Length")
        if int(length) > limit:  # the body is left unread (`refuse` closes the connection)
            raise RequestError(413, upload_limit_message(name, int(length), limit))
        data = self.rfile.read(int(length))
        if len(data) != int(length):
            raise RequestError(400, f"{name}: the body ended after {len(data)} of {length} bytes")
        return data

    def json_body(self) -> dict[str, Any]:
        try:
            payload = json.loads(self.body(MAX_REQUEST_BYTES))
        except ValueError as err:
            raise RequestError(400, f"the request is not JSON ({err})") from err
        if not isinstance(payload, dict):
            raise RequestError(400, "the request must be a JSON object")
        return payload

    # ------------------------------------------------------------------------------------------- routes
    def handle_route(self, method: str) -> None:
        if not self.local_request():
            return self.refuse(403, "this app answers only its own page on 127.0.0.1")
        parts = urlsplit(self.path)
        try:
            route = ROUTES.get((method, parts.path))
            if route is not None:
                return route(self, parse_qs(parts.query))
            segments = parts.path.split("/")
            if method == "GET" and len(segments) == 5 and segments[:3] == ["", "api", "results"] \
                    and segments[4] == "grasps.json":
                return self.download(segments[3])
            return self.refuse(404, f"{parts.path[:80]}: no such page")
        except RequestError as err:
            return self.refuse(err.status, str(err))
        except USER_ERRORS as err:
            return self.refuse(400, self.state.one_line(err))
        except Exception as err:  # noqa: BLE001 - a bug must not stop the server; the page shows the line
            log.error("%s %s failed:\n%s", method, parts.path, traceback.format_exc())
            return self.refuse(500, f"internal error: {type(err).__name__}: {err}")

    def do_GET(self) -> None:  # noqa: N802 - the base class's name
        self.handle_route("GET")

    def do_POST(self) -> None:  # noqa: N802
        self.handle_route("POST")

    def page(self, _query: dict) -> None:
        self.reply(200, page_html(), "text/html; charset=utf-8",
                   {"Content-Security-Policy": "default-src 'self'; img-src 'self' data:; "
                                               "style-src 'self' 'unsafe-inline'; script-src 'self' 'unsafe-inline'"})

    def config(self, _query: dict) -> None:
        state = self.state
        self.reply_json(200, {"checkpoints": [{"index": i, "label": label, "modality": modality}
                                              for i, (label, modality) in enumerate(zip(state.labels,
                                                                                         state.modalities, strict=True))],
                              "grippers": state.grippers, "max_upload_bytes": state.max_upload_bytes})

    def examples(self, _query: dict) -> None:
        self.reply_json(200, {"examples": [{"name": scene.name} for scene in self.state.examples()]})

    def upload(self, query: dict) -> None:
        name = (query.get("name") or ["upload"])[0]
        data = self.body(self.state.max_upload_bytes, name)
        self.reply_json(200, {"token": self.state.add_upload(name, data), "bytes": len(data)})

    def detect(self, _query: dict) -> None:
        self.reply_json(200, {"results": self.state.detect(self.json_body())})

    def trials(self, _query: dict) -> None:
        token = self.json_body().get("result")
        self.reply_json(200, {"trials": self.state.trials(str(token))})

    def download(self, token: str) -> None:
        found = self.state.result(token)
        self.reply(200, found.json_path.read_bytes(), "application/json",
                   {"Content-Disposition": f'attachment; filename="{found.json_path.name}"'})


ROUTES = {("GET", "/"): AppHandler.page, ("GET", "/index.html"): AppHandler.page,
          ("GET", "/api/config"): AppHandler.config, ("GET", "/api/examples"): AppHandler.examples,
          ("POST", "/api/upload"): AppHandler.upload, ("POST", "/api/detect"): AppHandler.detect,
          ("POST", "/api/trials"): AppHandler.trials}


class AppServer(ThreadingHTTPServer):
    """A `ThreadingHTTPServer` carrying the app's state and its temporary folder (removed by `close`)."""

    daemon_threads = True

    def __init__(self, state: AppState, host: str = "127.0.0.1", port: int = 0) -> None:
        self.state = state
        super().__init__((host, port), AppHandler)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def close(self) -> None:
        self.shutdown()
        self.server_close()
        shutil.rmtree(self.state.root, ignore_errors=True)


def make_server(checkpoints: list[str] | None = None, host: str = "127.0.0.1", port: int = 0,
                max_upload_mb: float = 32.0, device: str = "cpu", precision: str | None = None,
                runtime: str = "torch", own_tempdir: bool = False) -> AppServer:
    """An `AppServer` on ``host:port`` (0: a free port) with its state in a new temporary folder; serve it with
    ``serve_forever()`` (or `start_in_thread`) and stop it with ``close()``. ``own_tempdir`` (the command
    line's): this process's other temporary files go into that folder too (`tempfile.tempdir` and ``$TMPDIR``:
    the ONNX export of ``--runtime onnxruntime``, the ``.ses`` file ONNX Runtime's library writes, ...)."""
    paths = checkpoint_paths([str(DEFAULT_CHECKPOINTS)] if not checkpoints else list(checkpoints))
    root = Path(tempfile.mkdtemp(prefix="effgrasp-app-"))
    if own_tempdir:
        (root / "tmp").mkdir()
        tempfile.tempdir = os.environ["TMPDIR"] = str(root / "tmp")
    try:
        state = AppState(paths, root, device=device, precision=precision, runtime=runtime,
                         max_upload_bytes=int(max_upload_mb * 1e6))
        return AppServer(state, host, port)
    except BaseException:
        shutil.rmtree(root, ignore_errors=True)
        raise


def start_in_thread(server: AppServer) -> threading.Thread:
    """Serve ``server`` from a daemon thread (tests, benchmarks); ``server.close()`` stops it."""
    thread = threading.Thread(target=server.serve_forever, name="effgrasp-app", daemon=True)
    thread.start()
    return thread


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="effgrasp-app", description=__doc__.splitlines()[0].strip("`: "))
    parser.add_argument("--checkpoints", nargs="+", metavar="FILE|DIR",
                        help=f"checkpoint files or folders of *.ckpt (default: {DEFAULT_CHECKPOINTS})")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=0, help="port (default: a free one)")
    parser.add_argument("--max-upload-mb", type=float, default=32.0, help="largest upload, MB (default 32)")
    parser.add_argument("--device", default="cpu", help="the detectors' torch device (default cpu)")
    parser.add_argument("--precision", default=None, help="as effgrasp-predict's precision= (default: the hardware's)")
    parser.add_argument("--runtime", default="torch", help="torch or onnxruntime, as effgrasp-predict's runtime=")
    parser.add_argument("--open", action="store_true", help="open the page in the default browser")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else list(argv))
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        server = make_server(args.checkpoints, args.host, args.port, args.max_upload_mb, args.device,
                             args.precision, args.runtime, own_tempdir=True)
    except (*USER_ERRORS, OSError) as err:
        print(f"effgrasp-app: error: {str(err).splitlines()[0]}", file=sys.stderr)
        return 2
    print(f"effgrasp-app: {server.url} ({len(server.state.paths)} checkpoints: {', '.join(server.state.labels)}); "
          "Ctrl-C stops it", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # a plain kill also removes the temporary folder
    if args.open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        shutil.rmtree(server.state.root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
