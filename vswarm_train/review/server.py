"""The review page's server: the queue of one dataset on ``http://127.0.0.1:PORT/?token=...``.

Loopback only, and every request must carry the run's random token (``?token=`` or the
``X-Token`` header), as Jupyter does: another user of the machine, or a page in the browser
from elsewhere, can neither read the frames nor answer for you. Nothing is served by path: the
page and its script are the package's two files, a frame's image and document are looked up by
its position in the queue, and a file that resolves outside the dataset (a symlink planted in
``review/``) is refused. Each answer is written at once, atomically, into the frame's LabelMe
document and appended to ``review/log.jsonl``, under one lock, so two answers at once (two
tabs) never interleave.
"""

from __future__ import annotations

import datetime
import hmac
import json
import secrets
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from ..boxes import BoxXYXY
from ..files import atomic_write_text
from ..formats import labelme_rectangle, read_json, read_labelme
from .apply import ANSWERS, read_answer
from .queue import QueueItem, item_paths, read_queue, review_folder

HOST = "127.0.0.1"
STATIC = {
    "/": ("review.html", "text/html; charset=utf-8"),
    "/review.js": ("review.js", "text/javascript; charset=utf-8"),
}
MAX_BODY = 64 * 1024  # an answer is a few boxes


def static_file(name: str) -> bytes:
    return resources.files("vswarm_train.review").joinpath("static", name).read_bytes()


class ReviewState:
    """The dataset under review, its queue and the lock every write takes."""

    def __init__(self, root: Path, token: str | None = None):
        self.root = Path(root).resolve()
        self.items: list[QueueItem] = read_queue(self.root)
        self.token = token or secrets.token_urlsafe(24)
        self.lock = threading.Lock()

    def inside(self, path: Path) -> Path | None:
        """``path`` resolved (symlinks followed) where it stays inside the dataset, else None."""
        resolved = path.resolve()
        return resolved if resolved.is_relative_to(self.root) and resolved.is_file() else None

    def item_json(self, k: int) -> dict:
        """What the page shows of queued frame ``k``: where it is, why it is queued, its boxes
        now (the document's), the autolabel, and the answer so far."""
        item = self.items[k]
        json_path, _ = item_paths(self.root, item)
        boxes, width, height = read_labelme(json_path)
        doc = read_json(json_path)
        answer = read_answer(self.root, item)
        labelme = self.root / "labelme" / item.flight / f"{item.frame}.json"
        autolabel = read_labelme(labelme)[0] if labelme.exists() else boxes
        return {
            "id": k,
            "flight": item.flight,
            "frame": item.frame,
            "purpose": item.purpose,
            "rank": item.rank,
            "score": item.score,
            "signals": item.signals,
            "width": width,
            "height": height,
            "boxes": [b.as_list() for b in boxes],
            "autolabel": [b.as_list() for b in autolabel],
            "detection": list(item.detection),  # [x1, y1, x2, y2, score] or []
            "answer": answer.answer if answer else None,
            "reason": ((doc.get("flags") or {}).get("vswarm") or {}).get("reason"),
        }

    def answer(self, k: int, body: dict) -> dict:
        """Save the page's answer for frame ``k``: its boxes into the LabelMe document (with
        ``flags.vswarm``), a line into log.jsonl; returns the frame as it now is."""
        answer = body.get("answer")
        if answer not in (*ANSWERS, "undo"):
            raise ValueError(f"answer must be one of {(*ANSWERS, 'undo')}, got {answer!r}")
        item = self.items[k]
        json_path, _ = item_paths(self.root, item)
        with self.lock:
            doc = read_json(json_path)
            before = {
                "boxes": [b.as_list() for b in read_labelme(json_path)[0]],
                "flags": doc.get("flags") or {},
            }
            boxes = [] if answer == "reject" else [_box(b, doc) for b in body.get("boxes", [])]
            doc["shapes"] = [labelme_rectangle(b) for b in boxes]
            flags = dict(doc.get("flags") or {})
            if answer == "undo":  # back to the document as `vswarm review` wrote it
                flags.pop("vswarm", None)
            else:
                flags["vswarm"] = {"answer": answer, "reason": body.get("reason") or ""}
            doc["flags"] = flags
            atomic_write_text(json_path, json.dumps(doc, indent=2) + "\n")
            line = {
                "time": datetime.datetime.now(datetime.timezone.utc).isoformat(),
                "flight": item.flight,
                "frame": item.frame,
                "answer": answer,
                "before": before,
                "after": {"boxes": [b.as_list() for b in boxes], "flags": flags},
            }
            with (review_folder(self.root) / "log.jsonl").open("a") as f:
                f.write(json.dumps(line) + "\n")
        return self.item_json(k)


def _box(values, doc: dict) -> BoxXYXY:
    """A box the page sent, ordered and kept inside the image."""
    x1, y1, x2, y2 = (float(v) for v in values)
    box = BoxXYXY(min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2))
    box = box.clip(int(doc["imageWidth"]), int(doc["imageHeight"]))
    if box.width < 1 or box.height < 1:
        raise ValueError(f"a box must be at least 1 px wide and high, got {values}")
    return box


def make_handler(state: ReviewState):
    class Handler(BaseHTTPRequestHandler):
        server_version = "vswarm-review"

        def log_message(self, *args) -> None:  # the terminal shows the progress, not requests
            pass

        def _authorised(self) -> bool:
            query = parse_qs(urlsplit(self.path).query)
            given = self.headers.get("X-Token") or (query.get("token") or [""])[0]
            return hmac.compare_digest(given.encode(), state.token.encode())

        def _send(self, status: int, body: bytes, kind: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, obj, status: int = HTTPStatus.OK) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _error(self, status: int, message: str) -> None:
            self._json({"error": message}, status)

        def _item(self, text: str) -> int | None:
            return int(text) if text.isdigit() and int(text) < len(state.items) else None

        def do_GET(self) -> None:
            if not self._authorised():
                return self._error(HTTPStatus.FORBIDDEN, "missing or wrong token")
            path = urlsplit(self.path).path
            if path in STATIC:
                name, kind = STATIC[path]  # the page's script asks with the token too
                body = static_file(name).replace(b"__TOKEN__", state.token.encode())
                return self._send(HTTPStatus.OK, body, kind)
            if path == "/api/queue":
                return self._json([state.item_json(k) for k in range(len(state.items))])
            parts = path.split("/")
            if len(parts) == 4 and parts[:3] == ["", "api", "image"]:
                k = self._item(parts[3])
                if k is not None:
                    image = state.inside(item_paths(state.root, state.items[k])[1])
                    if image is None:
                        return self._error(HTTPStatus.FORBIDDEN, "image outside the dataset")
                    return self._send(HTTPStatus.OK, image.read_bytes(), "image/png")
            return self._error(HTTPStatus.NOT_FOUND, "not found")

        def do_POST(self) -> None:
            if not self._authorised():
                return self._error(HTTPStatus.FORBIDDEN, "missing or wrong token")
            parts = urlsplit(self.path).path.split("/")
            answering = len(parts) == 4 and parts[:3] == ["", "api", "answer"]
            k = self._item(parts[3]) if answering else None
            if k is None:
                return self._error(HTTPStatus.NOT_FOUND, "not found")
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                return self._error(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "answer too large")
            if state.inside(item_paths(state.root, state.items[k])[0]) is None:
                return self._error(HTTPStatus.FORBIDDEN, "document outside the dataset")
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
                return self._json(state.answer(k, body))
            except (ValueError, TypeError, KeyError) as e:
                return self._error(HTTPStatus.BAD_REQUEST, str(e))

    return Handler


def make_server(state: ReviewState, port: int = 0) -> ThreadingHTTPServer:
    """A server on the loopback address (``port`` 0: a free one), not yet serving."""
    server = ThreadingHTTPServer((HOST, port), make_handler(state))
    server.daemon_threads = True
    return server


def page_url(server: ThreadingHTTPServer, state: ReviewState) -> str:
    return f"http://{HOST}:{server.server_address[1]}/?token={state.token}"
