"""Real processes for service tests: `genulab serve` / `genulab worker` on 127.0.0.1, an HTTP client that
logs in and sends the CSRF header like the dashboard does."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[3]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def service_env(data_dir: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GENULAB_")}
    env.update({"GENULAB_DATA_DIR": str(data_dir), "GENULAB_DEMO": "false", "PYTHONUNBUFFERED": "1"})
    env.update({k: str(v) for k, v in extra.items()})
    return env


def genulab(*args: str, env: dict[str, str], timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "backend.cli", *args], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


class Process:
    """A `genulab` subprocess whose output goes to a log file (read it on failure)."""

    def __init__(self, args: list[str], env: dict[str, str], log_path: Path) -> None:
        self.args, self.env, self.log_path = args, env, log_path
        self._log = open(log_path, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "backend.cli", *args], env=env, cwd=REPO,
                                     stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill9(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout: float = 20) -> int | None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
            except ProcessLookupError:
                pass
        self._log.close()
        return self.proc.returncode


class Server(Process):
    def __init__(self, data_dir: Path, env: dict[str, str], port: int | None = None,
                 extra_args: tuple[str, ...] = ()) -> None:
        self.port = port or free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        super().__init__(["serve", "--host", "127.0.0.1", "--port", str(self.port), *extra_args], env,
                         data_dir.parent / f"serve-{self.port}.log")

    def wait_ready(self, timeout: float = 120) -> Server:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not self.alive():
                raise RuntimeError(f"genulab serve exited ({self.proc.returncode}):\n{self.log()}")
            try:
                if httpx.get(self.base_url + "/api/health", timeout=2).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError(f"genulab serve did not answer within {timeout} s:\n{self.log()}")


class Api:
    """httpx client that keeps the cookies and echoes the csrftoken cookie in X-CSRF-Token."""

    def __init__(self, base_url: str) -> None:
        self.http = httpx.Client(base_url=base_url, timeout=60)

    def login(self, email: str, password: str) -> httpx.Response:
        r = self.http.post("/api/auth/login", json={"email": email, "password": password})
        r.raise_for_status()
        return r

    def _csrf(self) -> dict[str, str]:
        token = self.http.cookies.get("csrftoken")
        return {"X-CSRF-Token": token} if token else {}

    def get(self, url: str, **kw) -> httpx.Response:
        return self.http.get(url, **kw)

    def post(self, url: str, **kw) -> httpx.Response:
        return self.http.post(url, headers={**self._csrf(), **kw.pop("headers", {})}, **kw)

    def delete(self, url: str, **kw) -> httpx.Response:
        return self.http.delete(url, headers={**self._csrf(), **kw.pop("headers", {})}, **kw)

    def create_patient(self, name: str = "Test Patient", **fields) -> int:
        r = self.post("/api/patients", json={"display_name": name, **fields})
        assert r.status_code == 201, r.text
        return r.json()["id"]

    def upload(self, patient_id: int, files: list[tuple[str, bytes]], side: str = "right", task: str = "lunge",
               **fields: str) -> httpx.Response:
        return self.post(f"/api/patients/{patient_id}/sessions",
                         files=[("files", (name, content, "application/octet-stream")) for name, content in files],
                         data={"side": side, "task": task, **fields})

    def wait_analysed(self, session_id: int, timeout: float = 180) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r = self.get(f"/api/sessions/{session_id}")
            assert r.status_code == 200, r.text
            j = r.json()
            if j["status"] in ("done", "failed"):
                return j
            time.sleep(0.25)
        raise AssertionError(f"session {session_id} not analysed within {timeout} s: {j}")
