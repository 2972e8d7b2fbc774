"""``genulab serve``, ``genulab worker``, ``genulab create-user``: the service's command line."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time


def _settings(args):
    """The Settings, or one line naming the bad GENULAB_* variable (exit 2)."""
    from pydantic import ValidationError

    from backend.cli_errors import CliInputError
    from backend.settings import Settings

    overrides = {}
    if getattr(args, "data_dir", None):
        overrides["data_dir"] = args.data_dir
    try:
        return Settings(**overrides)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = str(err["loc"][0]) if err.get("loc") else "?"
        name = "--data-dir" if field == "data_dir" and overrides else f"GENULAB_{field.upper()}"
        raise CliInputError(f"{name}: {err['msg']} (got {err.get('input')!r})") from None


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return "the configured URL"


def _prepare(settings):
    """Data dir, schema; returns the session factory.  Unusable settings → one line (exit 2)."""
    from sqlalchemy.exc import ArgumentError, OperationalError

    from backend.cli_errors import CliInputError
    from backend.db.engine import migrate, session_factory

    try:
        settings.ensure_data_dir()
    except OSError as exc:
        raise CliInputError(f"data dir {settings.data_dir}: cannot create it ({exc.strerror or exc})") from None
    url = settings.resolved_database_url
    try:
        migrate(url, settings.data_dir / "migrate.lock")
    except OperationalError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
        raise CliInputError(f"GENULAB_DATABASE_URL: cannot use the database {_safe_url(url)} ({reason})") from None
    except (ArgumentError, ModuleNotFoundError) as exc:
        raise CliInputError(f"GENULAB_DATABASE_URL: {_safe_url(url)} is not a usable database URL ({exc})") from None
    return session_factory(url)


def _sweep_staging(settings) -> None:
    """Remove the staging directories a killed process left in ``<data dir>/tmp`` (each a full copy of an
    upload); those another live process is using are locked and kept (backend/services/staging.py,
    :func:`sweep_stale_staging`; issue 15.8)."""
    from backend.services.staging import sweep_stale_staging

    removed = sweep_stale_staging(settings.data_dir / "tmp")
    if removed:
        print(f"genulab: removed {len(removed)} staging folder(s) left in {settings.data_dir / 'tmp'} by a "
              f"stopped process", flush=True)


def _queue(settings):
    from backend.cli_errors import CliInputError
    from backend.jobs import JobQueue


    try:
        return JobQueue(settings)
    except ValueError as exc:
        raise CliInputError(str(exc)) from None


def _logging() -> None:
    logging.basicConfig(level=os.environ.get("GENULAB_LOG_LEVEL", "INFO"),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("huey").setLevel(logging.WARNING)
    logging.getLogger("alembic").setLevel(logging.WARNING)


def cmd_serve(args) -> int:
    import uvicorn

    from backend.api.app import create_app
    from backend.services.demo import ensure_demo

    _logging()
    settings = _settings(args)
    db_factory = _prepare(settings)
    _sweep_staging(settings)
    queue = _queue(settings)
    login = ensure_demo(db_factory, settings.data_dir) if settings.demo else None
    app = create_app(settings, queue)

    consumer, stop = None, threading.Event()
    if settings.embedded_workers > 0:
        consumer = queue.consumer(settings.embedded_workers)
        consumer.start()           # threads; its signal handlers are replaced by uvicorn's below
    # also without embedded workers: the analyses of a crashed worker are re-queued even when no other
    # worker is running its own recovery loop
    queue.start_recovery_loop(stop)
    url = f"http://{args.host}:{args.port}/"
    print(f"genulab: dashboard at {url}  (data in {settings.data_dir})", flush=True)
    if login:
        print(f"genulab: demo login  e-mail {login[0]}  password {login[1]}", flush=True)
    # X-Forwarded-For/-Proto only from the configured proxies (uvicorn's default trusts 127.0.0.1)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level="warning", access_log=False,
                            timeout_graceful_shutdown=5, proxy_headers=bool(settings.trusted_proxies),
                            forwarded_allow_ips=settings.trusted_proxies or "")
    server = uvicorn.Server(config)
    signalled: list[float] = []          # when SIGTERM/SIGINT came: the workers' grace counts from then
    uvicorn_exit = server.handle_exit

    def handle_exit(sig, frame) -> None:
        signalled.append(time.monotonic())
        uvicorn_exit(sig, frame)

    server.handle_exit = handle_exit
    try:
        server.run()
    except SystemExit:          # uvicorn exits (code 3) when it cannot start, e.g. the port is taken
        if server.started:
            raise
    finally:
        stop.set()
        if consumer is not None:
            spent = time.monotonic() - signalled[0] if signalled else 0.0
            queue.shutdown(consumer, max(0.0, settings.worker_grace_s - spent))
    if not server.started:      # uvicorn has logged why (e.g. the address is in use)
        print(f"genulab serve: could not listen on {args.host}:{args.port} (is another program using that "
              f"port? try --port)", file=sys.stderr)
        return 2
    return 0


def cmd_worker(args) -> int:
    _logging()
    settings = _settings(args)
    _prepare(settings)
    _sweep_staging(settings)
    queue = _queue(settings)
    stop = threading.Event()
    queue.start_recovery_loop(stop)
    print(f"genulab worker: {args.workers} analysis thread(s) on "
          f"{'Redis ' + settings.queue_url if settings.queue_url else 'the SQLite queue in ' + str(settings.data_dir)}",
          flush=True)
    try:
        # returns on SIGTERM/SIGINT once the running analyses are done or, after GENULAB_WORKER_GRACE_S,
        # handed back to the queue
        queue.run_consumer(queue.consumer(args.workers))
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
