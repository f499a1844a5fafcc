"""seamsim as a service: REST API + job queue + live view + browser page (see server/README.md)."""

from .settings import Settings


def create_app(settings=None, queue=None):
    from .app import create_app as _create
    return _create(settings, queue)


__all__ = ["Settings", "create_app", "serve"]


def serve(settings: Settings, queue=None) -> int:
    """Run the service with uvicorn until interrupted (Ctrl-C / SIGTERM: running jobs are re-queued).
    Returns 2 (with the reason on stderr, no traceback) when the data directory cannot be used.
    queue: another JobQueue than the embedded one (server.rayqueue.RayQueue for --queue ray)."""
    import logging
    import sys

    import uvicorn

    from .store import StoreCorrupt

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        stream=sys.stderr)
    app = create_app(settings, queue)
    try:
        app.state.queue.open()  # database checks and recovery, before anything listens
    except (StoreCorrupt, RuntimeError, OSError) as e:
        print(f"seamsim serve: cannot start: {e}", file=sys.stderr, flush=True)
        return 2
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info",
                            timeout_graceful_shutdown=5, ws_max_size=64 * 1024 * 1024)
    server = uvicorn.Server(config)
    print(f"seamsim: http://{settings.host}:{settings.port}/  (API docs at /docs, data in "
          f"{settings.data_dir.resolve()})", file=sys.stderr, flush=True)
    server.run()
    return 0
