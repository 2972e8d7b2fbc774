"""Background analyses on Huey: SQLite queue in the data dir (embedded default) or Redis (scale-out).

A job receives an analysis id only, and is enqueued by the API after the transaction that stored the
upload commits.  Every consumer process (``genulab serve``'s embedded one, each ``genulab worker``) also
runs a recovery loop (:func:`backend.services.sessions.recover_lost_analyses`) so that no analysis stays
"running" after its worker crashed.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

from huey import RedisHuey, SqliteHuey
from huey.api import Huey

from backend.db.engine import session_factory
from backend.services.sessions import recover_lost_analyses, run_analysis
from backend.settings import Settings

log = logging.getLogger("genulab.jobs")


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
        db_factory = session_factory(settings.resolved_database_url)

        @self.huey.task(name="analyze_session")
        def analyze_session(analysis_id: int) -> None:
            status = run_analysis(db_factory, int(analysis_id), settings.data_dir / "tmp",
                                  heartbeat_s=settings.job_heartbeat_s)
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
                except Exception:      # database briefly unreachable: try again next period
                    log.warning("recovery check failed", exc_info=True)
                if stop.wait(period):
                    return

        t = threading.Thread(target=loop, name="genulab-recovery", daemon=True)
        t.start()
        return t

    def consumer(self, workers: int):
        return self.huey.create_consumer(workers=max(1, workers), worker_type="thread", periodic=False,
                                         initial_delay=0.05, max_delay=0.5, check_worker_health=True)
