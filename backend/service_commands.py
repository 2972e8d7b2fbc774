"""``genulab serve``, ``genulab worker``, ``genulab create-user``: the service's command line."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading


def _settings(args):
    from backend.settings import Settings

    overrides = {}
    if getattr(args, "data_dir", None):
        overrides["data_dir"] = args.data_dir
    return Settings(**overrides)


def _prepare(settings):
    """Data dir, schema; returns the session factory."""
    from backend.db.engine import migrate, session_factory

    settings.ensure_data_dir()
    migrate(settings.resolved_database_url, settings.data_dir / "migrate.lock")
    return session_factory(settings.resolved_database_url)


def _logging() -> None:
    logging.basicConfig(level=os.environ.get("GENULAB_LOG_LEVEL", "INFO"),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("huey").setLevel(logging.WARNING)
    logging.getLogger("alembic").setLevel(logging.WARNING)


def cmd_serve(args) -> int:
    import uvicorn

    from backend.api.app import create_app
    from backend.jobs import JobQueue
    from backend.services.demo import ensure_demo

    _logging()
    settings = _settings(args)
    db_factory = _prepare(settings)
    login = ensure_demo(db_factory, settings.data_dir) if settings.demo else None
    queue = JobQueue(settings)
    app = create_app(settings, queue)

    consumer, stop = None, threading.Event()
    if settings.embedded_workers > 0:
        consumer = queue.consumer(settings.embedded_workers)
        consumer.start()           # threads; its signal handlers are replaced by uvicorn's below
        queue.start_recovery_loop(stop)
    url = f"http://{args.host}:{args.port}/"
    print(f"genulab: dashboard at {url}  (data in {settings.data_dir})", flush=True)
    if login:
        print(f"genulab: demo login  e-mail {login[0]}  password {login[1]}", flush=True)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning", access_log=False,
                            timeout_graceful_shutdown=5)
    try:
        uvicorn.Server(config).run()
    finally:
        stop.set()
        if consumer is not None:
            consumer.stop(graceful=True)
    return 0


def cmd_worker(args) -> int:
    from backend.jobs import JobQueue

    _logging()
    settings = _settings(args)
    _prepare(settings)
    queue = JobQueue(settings)
    stop = threading.Event()
    queue.start_recovery_loop(stop)
    print(f"genulab worker: {args.workers} analysis thread(s) on "
          f"{'Redis ' + settings.queue_url if settings.queue_url else 'the SQLite queue in ' + str(settings.data_dir)}",
          flush=True)
    try:
        queue.consumer(args.workers).run()     # returns on SIGINT/SIGTERM after finishing running jobs
    finally:
        stop.set()
    return 0


def cmd_create_user(args) -> int:
    from backend.services.accounts import AccountError, create_user

    settings = _settings(args)
    db_factory = _prepare(settings)
    with db_factory() as db:
        try:
            user = create_user(db, args.email, args.password, args.clinic, admin=args.admin,
                               full_name=args.name or "")
        except AccountError as exc:
            print(f"genulab create-user: {exc}", file=sys.stderr)
            return 2
        db.commit()
        print(f"created {user.role} {user.email} in clinic {args.clinic!r}")
    return 0


def add_service_commands(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("serve", help="run the dashboard and API (with an embedded analysis worker)")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default: this machine only)")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--data-dir", help="where the database, queue and key live (GENULAB_DATA_DIR)")
    s.set_defaults(func=cmd_serve)

    w = sub.add_parser("worker", help="run analysis workers only (scale-out: PostgreSQL + Redis)")
    w.add_argument("--workers", type=int, default=1, help="analysis threads in this process")
    w.add_argument("--data-dir")
    w.set_defaults(func=cmd_worker)

    u = sub.add_parser("create-user", help="add a clinician (or --admin) to a clinic (created if new)")
    u.add_argument("--email", required=True)
    u.add_argument("--password", required=True)
    u.add_argument("--clinic", required=True, help="clinic name")
    u.add_argument("--admin", action="store_true")
    u.add_argument("--name", help="full name")
    u.add_argument("--data-dir")
    u.set_defaults(func=cmd_create_user)
