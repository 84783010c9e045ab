"""Stand-ins for the Hugging Face Hub, so that Hub code is tested without a network.

- :func:`build_cache`: a hub cache laid out as huggingface_hub writes it (blobs, refs, snapshots), for
  tests under ``HF_HUB_OFFLINE``.
- :class:`FakeHub`: an HTTP server on 127.0.0.1 answering ``/{repo}/resolve/{revision}/{file}`` with
  the headers huggingface_hub expects, so that the real download path runs (blobs, refs, errors).
"""

from __future__ import annotations

import hashlib
import os
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import ClassVar


def build_cache(cache: Path, repo_id: str, commit: str, files: dict[str, bytes], branch: str = "main") -> None:
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / branch).write_text(commit)
    snapshot = repo / "snapshots" / commit
    snapshot.mkdir(parents=True, exist_ok=True)
    (repo / "blobs").mkdir(exist_ok=True)
    for name, data in files.items():
        etag = hashlib.sha256(data).hexdigest()
        (repo / "blobs" / etag).write_bytes(data)
        os.symlink(f"../../blobs/{etag}", snapshot / name)


class FakeHub:
    """``files[(repo_id, commit, filename)] = bytes``; ``branches[(repo_id, "main")] = commit``.
    ``requests`` records every (method, path) it was asked."""

    def __init__(self) -> None:
        self.files: dict[tuple[str, str, str], bytes] = {}
        self.branches: dict[tuple[str, str], str] = {}
        self.requests: list[tuple[str, str]] = []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: object) -> None:  # keep the test output clean
                pass

            def _answer(self, body: bool) -> None:
                hub.requests.append((self.command, self.path))
                parts = self.path.split("?")[0].strip("/").split("/")
                if len(parts) < 5 or parts[2] != "resolve":
                    self.send_response(404)
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                repo_id, revision, filename = f"{parts[0]}/{parts[1]}", parts[3], "/".join(parts[4:])
                commit = hub.branches.get((repo_id, revision), revision)
                data = hub.files.get((repo_id, commit, filename))
                if data is None:
                    known_repo = any(key[0] == repo_id for key in hub.files)
                    self.send_response(404 if known_repo else 401)
                    self.send_header("X-Error-Code", "EntryNotFound" if known_repo else "RepoNotFound")
                    self.send_header("X-Error-Message", "not found")
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                self.send_response(200)
                self.send_header("X-Repo-Commit", commit)
                self.send_header("ETag", f'"{hashlib.sha256(data).hexdigest()}"')
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                if body:
                    self.wfile.write(data)

            def do_HEAD(self) -> None:
                self._answer(body=False)

            def do_GET(self) -> None:
                self._answer(body=True)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> FakeHub:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


class FakeApi:
    """Records what ``push_to_hub`` asks of ``huggingface_hub.HfApi``; ``existing`` holds the
    (repo_id, revision, filename) the Hub already has."""

    created: ClassVar[list[dict]] = []
    uploads: ClassVar[list[dict]] = []
    existing: ClassVar[set[tuple[str, str | None, str]]] = set()

    @classmethod
    def reset(cls, existing: set[tuple[str, str | None, str]] = frozenset()) -> None:
        cls.created.clear()
        cls.uploads.clear()
        cls.existing = set(existing)

    def __init__(self, token: str | None = None) -> None:
        self.token = token

    def create_repo(self, repo_id: str, **kwargs: object) -> object:
        FakeApi.created.append({"repo_id": repo_id, **kwargs})
        return repo_id

    def file_exists(self, repo_id: str, filename: str, *, revision: str | None = None) -> bool:
        return (repo_id, revision, filename) in FakeApi.existing

    def upload_folder(self, *, repo_id: str, folder_path: str | Path, **kwargs: object) -> object:
        files = {p.name: p.read_bytes() for p in Path(folder_path).iterdir()}
        FakeApi.uploads.append({"repo_id": repo_id, "files": files, **kwargs})
        return type("CommitInfo", (), {"oid": "c" * 40})()
