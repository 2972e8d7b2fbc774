"""Background analyses on Huey: SQLite queue in the data dir (embedded default) or Redis (scale-out).

A job receives an analysis id only, and is enqueued by the API after the transaction that stored the
upload commits.  Every process (``genulab serve``, with or without embedded workers, and each ``genulab
worker``) also runs a recovery loop (:func:`backend.services.analysis_jobs.recover_lost_analyses`) so that no
analysis stays "running" after its worker crashed.

Stopping (SIGTERM, e.g. ``docker stop``, or SIGINT): :meth:`JobQueue.shutdown` takes no new job, lets the
running analyses finish for ``GENULAB_WORKER_GRACE_S``, then hands the unfinished ones back to the queue
(``queued`` again, enqueued at once for another worker) before the process exits.

The analyses use an engine and pool of their own (not the API's, also inside ``genulab serve``): a burst of
uploads cannot take their connections.  An overloaded database (pool timeout, "database is locked", server
unreachable) puts the analysis back to ``queued``, its attempt not counted, and enqueues it again after
``BUSY_RETRY_S`` (issue 15.4).
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass, field

from huey import RedisHuey, SqliteHuey
from huey.api import Huey

from backend.db.engine import overload_reason, session_factory
from backend.services.analysis_jobs import hand_back, recover_lost_analyses, run_analysis, worker_name
from backend.settings import Settings

log = logging.getLogger("genulab.jobs")

BUSY_RETRY_S = 2.0       # an analysis given back by an overloaded database is enqueued again after this


def build_huey(settings: Settings) -> Huey:
    url = settings.queue_url
    if url and url.startswith(("redis://", "rediss://", "unix://")):
        return RedisHuey("genulab", url=url, results=False)
    if url:
        raise ValueError(f"GENULAB_QUEUE_URL: {url!r} is not a redis:// URL (leave it unset for the embedded "
                         f"SQLite queue)")
    settings.ensure_data_dir()
    return SqliteHuey("genulab", filename=str(settings.data_dir / "queue.db"), results=False)


@dataclass
class JobQueue:
    """The queue of one process: enqueue analyses, run consumers."""

    settings: Settings
    huey: Huey = field(init=False)

    def __post_init__(self) -> None:
        self.huey = build_huey(self.settings)
        settings = self.settings
        db_factory = session_factory(settings.resolved_database_url, "worker", settings.worker_pool)
        self._stopping = threading.Event()       # shutdown began: take no new job
        self._hand_back = threading.Event()      # the grace is over: running analyses stop and go back
        self._running: dict[int, str] = {}       # analysis id → worker name, running in this process
        self._running_lock = threading.Lock()
        self._handed: list[int] = []            # handed back by this process' shutdown

        @self.huey.task(name="analyze_session")
        def analyze_session(analysis_id: int) -> None:
            analysis_id = int(analysis_id)
            if self._stopping.is_set():          # taken off the queue while stopping: put it back untouched
                self.enqueue_analysis(analysis_id)
                return
            me = worker_name()
            with self._running_lock:
                self._running[analysis_id] = me
            try:
                status = run_analysis(db_factory, analysis_id, settings.data_dir / "tmp",
                                      heartbeat_s=settings.job_heartbeat_s, me=me, stop=self._hand_back)
            finally:
                with self._running_lock:
                    self._running.pop(analysis_id, None)
            if status == "handed back":
                self.enqueue_analysis(analysis_id)
                self._handed.append(analysis_id)
            elif status == "busy":               # queued again: a pause lets the database catch up
                self._stopping.wait(BUSY_RETRY_S)
                try:
                    self.enqueue_analysis(analysis_id)
                except Exception:                # the recovery loop enqueues forgotten queued analyses
                    log.warning("could not enqueue analysis %s again", analysis_id, exc_info=True)
            log.info("analysis %s: %s", analysis_id, status)

        self._analyze_task = analyze_session
        self._db_factory = db_factory

    def enqueue_analysis(self, analysis_id: int) -> None:
        self._analyze_task(int(analysis_id))

    def recover(self) -> dict:
        return recover_lost_analyses(self._db_factory, stale_after_s=self.settings.job_stale_after_s,
                                     max_attempts=self.settings.job_max_attempts, enqueue=self.enqueue_analysis)

    def start_recovery_loop(self, stop: threading.Event) -> threading.Thread:
        """Check for lost analyses now and then every half stale period, until ``stop`` is set."""
        period = max(0.5, self.settings.job_stale_after_s / 2)

        def loop() -> None:
            while True:
                try:
                    self.recover()
                except Exception as exc:      # database briefly unreachable: try again next period
                    reason = overload_reason(exc)
                    log.warning("recovery check failed%s", f": {reason}" if reason else "", exc_info=reason is None)
                if stop.wait(period):
                    return

        t = threading.Thread(target=loop, name="genulab-recovery", daemon=True)
        t.start()
        return t

    def consumer(self, workers: int):
        return self.huey.create_consumer(workers=max(1, workers), worker_type="thread", periodic=False,
                                         initial_delay=0.05, max_delay=0.5, check_worker_health=True)

    def running(self) -> dict[int, str]:
        with self._running_lock:
            return dict(self._running)

    def run_consumer(self, consumer) -> None:
        """``genulab worker``: run ``consumer`` until SIGTERM or SIGINT, then :meth:`shutdown` (a second
        signal cuts the grace short)."""
        consumer.start()                      # installs Huey's signal handlers: replaced by ours
        signals: list[int] = []
        requested, hurry = threading.Event(), threading.Event()

        def on_signal(signum, frame) -> None:
            signals.append(signum)
            (hurry if requested.is_set() else requested).set()

        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, on_signal)
        next_health = time.monotonic() + 10
        while not requested.wait(0.2):
            if time.monotonic() >= next_health:      # Huey's own loop restarts dead worker threads
                next_health = time.monotonic() + 10
                consumer.check_worker_health()
        log.warning("%s received", signal.Signals(signals[0]).name)
        self.shutdown(consumer, self.settings.worker_grace_s, hurry=hurry)

    def shutdown(self, consumer, grace_s: float, hurry: threading.Event | None = None) -> list[int]:
        """Stop ``consumer``: no new job; the running analyses may finish for ``grace_s`` seconds (less if
        ``hurry`` is set); then they are handed back to the queue (``queued``, enqueued again at once, the
        attempt not counted).  Returns the ids handed back."""
        self._stopping.set()
        consumer.stop_flag.set()              # Huey's workers take nothing more from the queue
        running = self.running()
        if running:
            log.warning("stopping: %d running analysis(es) %s may finish for %g s, then go back to the queue",
                        len(running), sorted(running), grace_s)
        deadline = time.monotonic() + max(0.0, grace_s)
        while self.running() and time.monotonic() < deadline and not (hurry is not None and hurry.is_set()):
            time.sleep(0.1)
        if self.running():
            self._hand_back.set()             # each stops at its next progress report and hands itself back
            soon = time.monotonic() + 2.0
            while self.running() and time.monotonic() < soon:
                time.sleep(0.05)
            for aid, me in self.running().items():      # still computing (a long stage): hand it back here
                try:
                    if hand_back(self._db_factory, aid, me):
                        self.enqueue_analysis(aid)
                        self._handed.append(aid)
                except Exception:             # the recovery loop of another process will find it stale
                    log.warning("could not hand back analysis %s", aid, exc_info=True)
        if self._handed:
            log.warning("handed back to the queue: analyses %s", sorted(self._handed))
        for _, thread in consumer.worker_threads:      # idle ones see the stop flag within their poll delay
            thread.join(1.0)
        return sorted(self._handed)
