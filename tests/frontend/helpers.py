"""Helpers for the dashboard's browser tests and bench/ui.py: the system Chromium and its flags, a real
`genulab serve` with two users in two clinics, a console/network watch for a page, simulated lunge files,
and small readers of the dashboard's DOM contract."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from tests.backend.service.harness import Api, Server, genulab, service_env

CLINIC_A = ("alice@clinic-a.example", "alice-password-1", "Clinic A")
CLINIC_B = ("bob@clinic-b.example", "bob-password-22", "Clinic B")

VIEWPORT = {"width": 1366, "height": 768}
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
    # nothing but the loopback server resolves: no request can leave the machine
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
]
LOCAL_HOSTS = {"127.0.0.1", "localhost", "[::1]", "::1"}
PLOTS = {"plot-flexion": "flexion", "plot-varus": "varus", "plot-rotation": "internal_rotation"}


def chromium_executable() -> str | None:
    """The system Chromium: ``$GENULAB_CHROMIUM``, else /usr/bin/chromium (Debian), else one on PATH."""
    wanted = os.environ.get("GENULAB_CHROMIUM")
    if wanted:
        return wanted if Path(wanted).is_file() and os.access(wanted, os.X_OK) else None
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file() and os.access(candidate, os.X_OK):
            return candidate
    return None


# ---- the server ------------------------------------------------------------------------------------------------

@dataclass
class Service:
    """A running `genulab serve` and the users created before it started (``"a"``, ``"b"``)."""
    server: Server
    env: dict
    users: dict = field(default_factory=dict)   # "a" / "b" → (email, password, clinic)

    @property
    def base_url(self) -> str:
        return self.server.base_url

    def api(self, who: str = "a") -> Api:
        api = Api(self.base_url)
        api.login(*self.users[who][:2])
        return api

    def stop(self) -> None:
        self.server.stop()


def start_service(root: Path, **settings: str) -> Service:
    """`genulab serve` on 127.0.0.1 over a fresh SQLite data dir in ``root``, no demo, two clinics."""
    data = root / "data"
    env = service_env(data, GENULAB_DEMO="false", GENULAB_UPLOAD_LIMIT_MB="20", **settings)
    users = {"a": CLINIC_A, "b": CLINIC_B}
    for email, password, clinic in users.values():
        r = genulab("create-user", "--email", email, "--password", password, "--clinic", clinic, env=env)
        assert r.returncode == 0, r.stderr
    return Service(Server(data, env).wait_ready(), env, users)


# ---- watching a page -------------------------------------------------------------------------------------------

@dataclass
class PageWatch:
    """What a page said while a test drove it: console errors, uncaught exceptions, failed requests (and those
    of them that tried to leave the machine), and every response with a status ≥ 400 (method, path, status)."""
    console_errors: list = field(default_factory=list)
    page_errors: list = field(default_factory=list)
    failed_requests: list = field(default_factory=list)
    external_requests: list = field(default_factory=list)
    http_errors: list = field(default_factory=list)

    def attach(self, page) -> PageWatch:
        page.genulab_watch = self          # wait_page names what the page said when it times out
        page.on("console", self._console)
        page.on("pageerror", lambda e: self.page_errors.append(str(e)))
        page.on("requestfailed", self._failed)
        page.on("response", lambda r: r.status >= 400 and self.http_errors.append(
            (r.request.method, urlsplit(r.url).path, r.status)))
        return self

    def _console(self, msg) -> None:
        if msg.type == "error":
            loc = msg.location or {}
            self.console_errors.append(f"{msg.text} @ {loc.get('url', '')}:{loc.get('lineNumber', '')}")

    def _failed(self, req) -> None:
        self.failed_requests.append(f"{req.method} {req.url}: {req.failure}")
        parts = urlsplit(req.url)
        if parts.scheme in ("http", "https", "ws", "wss") and parts.hostname not in LOCAL_HOSTS:
            self.external_requests.append(req.url)

    def mark(self) -> dict[str, int]:
        """Current lengths, to look only at what came after (``since``)."""
        return {k: len(v) for k, v in self.__dict__.items()}

    def since(self, mark: dict[str, int], what: str) -> list:
        return getattr(self, what)[mark[what]:]


# ---- simulated sessions ----------------------------------------------------------------------------------------

def lunge_file(directory: Path, seed: int, name: str = "lunge.csv", **kw):
    """A simulated right-knee lunge (MTw noise, 5 repetitions unless told) written as an open-CSV session:
    ``(Simulation, path)``."""
    from backend.formats.open_csv import write_session_csv
    from estimator.simulate import simulate

    if "duration_s" not in kw:
        kw.setdefault("repetitions", 5)
    sim = simulate("lunge", side="right", seed=seed, noise="mtw", **kw)
    path = Path(directory) / name
    write_session_csv(path, sim.recording)
    return sim, path


def truth_peaks(sim) -> list[float]:
    """Peak flexion (deg) of each simulated repetition: max of the true flexion within each interval."""
    t = sim.truth.time_s
    return [float(sim.truth.flexion_deg[(t >= a) & (t <= b)].max()) for a, b in sim.truth.repetitions_s]


# ---- the dashboard's DOM contract ------------------------------------------------------------------------------

def wait_page(page, name: str, timeout: float = 30_000) -> None:
    """Wait until ``document.body.dataset.page == name`` and ``dataset.ready == "1"``.  On a timeout the error
    names what the page showed instead (and, with a PageWatch attached, its uncaught errors); a dashboard that
    never started (an uncaught error and no page after 5 s) fails at once instead of after the whole timeout."""
    import time

    deadline = time.monotonic() + timeout / 1000
    started = time.monotonic()
    watch = getattr(page, "genulab_watch", None)
    while True:
        step = max(1.0, min(2.0, deadline - time.monotonic()))
        try:
            page.wait_for_function("name => document.body.dataset.page === name && "
                                   "document.body.dataset.ready === '1'", arg=name, timeout=step * 1000)
            return
        except Exception as exc:           # playwright's TimeoutError
            if "Timeout" not in type(exc).__name__ and "Timeout" not in str(exc):
                raise
            state = page.evaluate("""() => ({page: document.body.dataset.page, ready: document.body.dataset.ready,
                hash: location.hash, error: (document.getElementById('app-error') || {}).innerText || null})""")
            never_started = bool(watch and watch.page_errors) and not state["page"] and \
                time.monotonic() - started > 5
            if time.monotonic() >= deadline or never_started:
                said = f"; uncaught: {watch.page_errors}; console errors: {watch.console_errors}" if watch else ""
                raise AssertionError(f"page {name!r} (ready=1) not reached within "
                                     f"{time.monotonic() - started:.0f} s; the page shows {state}{said}") from exc


def open_session(page, base_url: str, sid: int) -> None:
    """Open session ``sid``'s page and wait until its repetitions/strides plot has its traces drawn."""
    page.goto(f"{base_url}/#/sessions/{sid}")
    wait_page(page, "session", timeout=60_000)
    page.wait_for_function("() => { const el = document.getElementById('cycles-plot');"
                           " return el && el._fullData && el._fullData.length > 0; }", timeout=30_000)


def login(page, base_url: str, email: str, password: str) -> None:
    """Log in through the login form (mouse and fill), and wait for the patients page."""
    page.goto(base_url + "/#/login")
    wait_page(page, "login")
    page.fill("#login-email", email)
    page.fill("#login-password", password)
    page.click("#login-submit")
    wait_page(page, "patients")


# JS: every plotly trace of a graph div as plain data (x, y, name, fill, type, mode); null when not plotted.
PLOT_DATA_JS = """id => {
  const el = document.getElementById(id);
  if (!el) return {exists: false};
  const svg = el.querySelector('.main-svg');
  const traces = Array.isArray(el.data) ? el.data.map(t => ({
      name: t.name ?? null, fill: t.fill ?? null, type: t.type ?? null, mode: t.mode ?? null,
      x: t.x ? Array.from(t.x, Number) : null, y: t.y ? Array.from(t.y, Number) : null})) : null;
  const box = el.getBoundingClientRect();
  return {exists: true, traces, drawn: !!(svg && el._fullData && el._fullData.length),
          width: box.width, height: box.height};
}"""

# JS: true when the three angle plots are drawn with their three traces and the angle has points.
PLOTS_DRAWN_JS = """ids => ids.every(id => {
  const el = document.getElementById(id);
  return el && Array.isArray(el.data) && el.data.length >= 3 && el.data[2].y && el.data[2].y.length > 0
      && el._fullData && el.querySelector('.main-svg .scatterlayer .trace');
})"""
